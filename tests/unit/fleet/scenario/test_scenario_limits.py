"""Scenario validation as a hostile user meets it (issue 12, findings 7, 12, 15, 16, 17):
bounded error output, the right line in arrays of tables, strict types, finite bounded numbers,
and settings that would do nothing refused before anything trains."""

from __future__ import annotations

import pytest

from fleet import scenario as sc
from fleet.cli import main as cli
from tests.helpers.fleet_runs import replace_exactly
from tests.helpers.paths import ROOT

QUICK = sc.default_text()


def _errors(text: str) -> list[str]:
    with pytest.raises(sc.ScenarioError) as ei:
        sc.parse(text, "s.toml")
    return str(ei.value).splitlines()


@pytest.mark.timeout(30)  # before the fix: 88 s and 418 KB for these 10,000 keys
def test_ten_thousand_unknown_keys_give_a_short_report(tmp_path, capsys):
    path = tmp_path / "many.toml"
    path.write_text('name = "x"\n' + "".join(f"key{i} = {i}\n" for i in range(10_000)))
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 21 and len(err) < 5_000
    assert "key0 (line 2): unknown key" in lines[0]
    assert lines[-1].endswith("... and 9980 more errors")


def test_a_huge_value_is_not_echoed():
    lines = _errors(f'name = "{"n" * 5_000_000}"\n')
    assert len(lines) == 1 and len(lines[0]) < 300 and "5000000 characters" in lines[0]


def test_arrays_of_tables_report_the_right_line():
    text = ('name = "x"\n'
            '[[faults]]\nkind = "drop"\nstage = 1\n'
            '[[faults]]\nkind = "duplicate"\nstage = 1\n'
            '[[faults]]\nkind = "hang"\nstage = 1\n')
    (line,) = _errors(text)
    assert "faults.2.kind (line 9)" in line  # the third [[faults]], not the first
    (line,) = _errors('name = "x"\n[[encounters]]\nstage = 1\n[[encounters]]\nstage = 1\n'
                      'latency_s = -1\n')
    assert "encounters.1.latency_s (line 6)" in line


def test_inline_and_dotted_keys_have_lines():
    (line,) = _errors('name = "x"\nlink = { loss = 2.0 }\n')
    assert "link.loss (line 2)" in line
    (line,) = _errors('name = "x"\nccl.n = 0\n')
    assert "ccl.n (line 2)" in line


@pytest.mark.parametrize(("old", "new", "key"), [
    ("seed = 0", "seed = true", "seed"),
    ("seed = 0", 'seed = "0"', "seed"),
    ("teachers = 3 ", "teachers = 3.0 ", "ccl.teachers"),
    ("hidden = 4096 ", 'hidden = "4096" ', "learning.hidden"),
    ("grid_size = 10", "grid_size = false", "world.grid_size"),
    ("query_s = 60", "query_s = true", "timeouts.query_s"),
])
def test_strict_types_where_numbers_belong(old, new, key):
    (line,) = _errors(replace_exactly(QUICK, old, new))
    assert key in line and "valid" in line


@pytest.mark.parametrize(("extra", "key"), [
    ("[link]\nbandwidth_bps = inf\n", "link.bandwidth_bps"),
    ("[link]\nlatency_s = nan\n", "link.latency_s"),
    ("[link]\nwindow_s = 1e300\n", "link.window_s"),
    ("[sweep]\nstrategies = ['rr']\nn = [2]\nbudgets_bytes = [0]\n", "sweep.budgets_bytes"),
    ("[sweep]\nstrategies = ['rr']\nn = [2]\nbudget_window_s = -inf\n", "sweep.budget_window_s"),
])
def test_numbers_are_finite_and_bounded(extra, key):
    (line,) = _errors(QUICK + "\n" + extra)
    assert key in line


def test_timeouts_and_names_that_fleet_up_could_not_use():
    (line,) = _errors(replace_exactly(QUICK, "ready_s = 300", "ready_s = 1e12"))
    assert "timeouts.ready_s" in line and "less than or equal" in line
    (line,) = _errors(replace_exactly(QUICK, 'name = "quickstart"', f'name = "{"a" * 56}"'))
    assert "at most 55" in line
    sc.parse(replace_exactly(QUICK, 'name = "quickstart"', f'name = "{"a" * 55}"'))


@pytest.mark.parametrize(("extra", "key", "needle"), [
    ('[[faults]]\nkind = "stop"\nstage = 4\n', "faults.0.stage", "does not exist"),
    ('[[faults]]\nkind = "kill"\nstage = 1\nrobot = "teacher7"\n', "faults.0.robot",
     "no robot 'teacher7'"),
    ('[[faults]]\nkind = "kill"\nstage = 1\nmid_transfer = true\nrobot = "student0"\n',
     "faults.0.robot", "needs a teacher"),
    ('[[faults]]\nkind = "drop"\nstage = 1\nrobot = "teacher1"\n', "faults.0.robot",
     "does not use"),
    ('[[faults]]\nkind = "stop"\nstage = 1\nloss = 0.1\n', "faults.0.loss", "does not use"),
    ('[[encounters]]\nstage = 5\n', "encounters.0.stage", "does not exist"),
    ('[[encounters]]\nstage = 1\n[[encounters]]\nstage = 1\n', "encounters.1.stage",
     "second link"),
    ('[dsi]\nnodes = 2\n', "dsi", "does nothing in a CCL run"),
])
def test_settings_that_would_do_nothing_are_refused(extra, key, needle):
    (line,) = _errors(QUICK + "\n" + extra)
    assert key in line and needle in line


def test_dsi_faults_and_ccl_tables_in_a_dsi_run():
    dsi = 'name = "d"\nmode = "dsi"\n[dsi]\nsessions = 4\nnodes = 2\ntopology = "{t}"\n'
    (line,) = _errors(dsi.format(t="star") + '[[faults]]\nkind = "restart"\nstage = 5\n')
    assert "faults.0.stage" in line and "4 sessions" in line
    (line,) = _errors(dsi.format(t="p2p") + '[[faults]]\nkind = "restart"\nstage = 2\n')
    assert "p2p" in line
    (line,) = _errors(dsi.format(t="star") + "[link]\nloss = 0.1\n")
    assert "[link] does nothing in a DSI run" in line


def test_every_shipped_scenario_is_still_valid():

    root = ROOT
    for path in [*(root / "scenarios").glob("*.toml"), *(root / "recordings" / "golden").glob(
            "*.toml")]:
        sc.load(path)
