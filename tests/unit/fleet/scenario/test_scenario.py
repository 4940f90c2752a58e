"""Scenario files: schema validation naming the key and line; the embedded default."""

from __future__ import annotations

import pytest

from fleet import scenario as sc
from fleet.cli import main as cli
from tests.helpers.fleet_runs import StaleReplacement, replace_exactly
from tests.helpers.paths import ROOT


def test_embedded_default_is_the_shipped_quickstart():
    assert sc.default_text() == (ROOT / "scenarios" / "quickstart.toml").read_text()
    s, _ = sc.load(None)
    assert s.name == "quickstart" and s.ccl.teachers == 3 and s.learning.hidden == 4096


def test_typo_in_key_names_key_and_line():
    text = replace_exactly(sc.default_text(), "strategy = ", "stratgy = ")
    with pytest.raises(sc.ScenarioError) as ei:
        sc.parse(text)
    msg = str(ei.value)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("stratgy"))
    assert "ccl.stratgy" in msg and f"line {line}" in msg and "unknown key" in msg


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('name = "x"\nseed = "zero"\n', "seed"),
        ('name = "x"\n[ccl]\nn = 0\n', "ccl.n"),
        ('name = "x"\n[ccl]\nstrategy = "telepathy"\n', "unknown strategy"),
        ('name = "x"\n[world]\ngrid_size = 1\n', "world.grid_size"),
        ('name = "x"\n[learning]\ndistill_steps = 0\n', "learning.distill_steps"),
        ('name = "x"\n[wrld]\n', "wrld"),
        ('name = "a/b"\n', "scenario name"),
        ('seed = 1\n', "name"),
        ('name = "x"\nseed = [\n', "not valid TOML"),
    ],
)
def test_invalid_scenarios(text, needle):
    with pytest.raises(sc.ScenarioError, match=needle.replace(".", r"\.")):
        sc.parse(text)


def test_cli_exit_2_on_typo_and_nothing_started(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(replace_exactly(sc.default_text(), "teachers = 3", "teachrs = 3"))
    out = tmp_path / "run"
    assert cli.main(["up", str(bad), "--out", str(out)]) == 2
    assert "ccl.teachrs" in capsys.readouterr().err
    assert not out.exists()


def test_cli_missing_file(tmp_path, capsys):
    assert cli.main(["up", str(tmp_path / "nope.toml")]) == 2
    assert "cannot read scenario" in capsys.readouterr().err


def test_a_stale_text_replacement_fails_loudly():
    with pytest.raises(StaleReplacement, match="found 0"):
        replace_exactly(sc.default_text(), "teachers = 99", "teachers = 1")
