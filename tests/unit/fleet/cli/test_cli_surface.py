"""The `fleet` command as a new user meets it (issue 28): `--version`, a `--help` that lists
every command, one plain sentence for a file that is not what a command reads (naming what it
is and what was expected), a run folder accepted for its fleet.mcap, and the docs' scenario
paths working from any folder."""

from __future__ import annotations

import shutil

import pytest

from fleet.cli import main as cli
from fleet.run.results import package_version
from recordings.json_export import export_json
from tests.helpers.paths import ROOT
from tests.helpers.view import GOLDEN

EXPECTED = "expected a fleet recording (the fleet.mcap of a run folder)"


def _run(capsys, argv: list[str]) -> tuple[int, str, str]:
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse's --version and --help
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_version(capsys):
    code, out, _ = _run(capsys, ["--version"])
    assert code == 0 and out.strip() == f"fleet {package_version()}"


def test_help_lists_every_command(capsys):
    code, out, _ = _run(capsys, ["--help"])
    assert code == 0
    listed = {line.split()[0] for line in out.splitlines() if line.startswith("    ")
              and not line.startswith("     ")}
    assert listed == set(cli.COMMANDS)
    assert f"Commands: {', '.join(cli.COMMANDS)}." in " ".join(out.split())  # and the text


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    export_json(GOLDEN / "ccl_small.mcap", tmp / "export.mcap")
    (tmp / "results.json").write_text('{"status": "ok"}')
    (tmp / "emptyrun").mkdir()
    return {
        "a TOML file (a scenario? `fleet up FILE` runs it), not an MCAP file":
            ROOT / "scenarios" / "quickstart.toml",
        "a JSON export (`fleet export --json`, for Foxglove), not the recording it was made "
        "from": tmp / "export.mcap",
        "a run's results.json (its recording is the fleet.mcap beside it), not an MCAP file":
            tmp / "results.json",
        "a text file, not an MCAP file": ROOT / "README.md",
        "a folder without a fleet.mcap": tmp / "emptyrun",
    }


@pytest.mark.parametrize("command", ["replay", "report", "view", "export"])
def test_a_file_that_is_not_a_recording_is_one_plain_sentence(capsys, tmp_path, bad_files,
                                                               command):
    extra = {"view": ["-o", str(tmp_path / "x.rrd")],
             "export": ["--json", "-o", str(tmp_path / "x.mcap")]}.get(command, [])
    for what, path in bad_files.items():
        code, out, err = _run(capsys, [command, str(path), *extra])
        assert code == 2 and out == ""
        lines = err.strip().splitlines()
        assert lines == [f"fleet {command}: {path}: {what}; {EXPECTED}"], lines
    for leak in ("magic", "unpack", "metadata record", "merge"):
        assert leak not in err
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_run_folder_stands_for_its_recording(capsys, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    shutil.copyfile(GOLDEN / "ccl_small.mcap", run / "fleet.mcap")
    code, out, _ = _run(capsys, ["report", str(run)])
    assert code == 0 and "total: 28 messages" in out
    code, _, err = _run(capsys, ["export", str(run), "--json", "-o", str(tmp_path / "x.mcap")])
    assert code == 0 and (tmp_path / "x.mcap").stat().st_size > 0, err


def test_the_docs_scenario_paths_work_from_any_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, _ = _run(capsys, ["check", "scenarios/fleet8.toml"])
    assert code == 0 and "valid scenario 'fleet8'" in out
    code, _, err = _run(capsys, ["check", "scenarios/no-such.toml"])
    assert code == 2
    assert err.strip() == (f"fleet: scenarios/no-such.toml: no such scenario file (looked in "
                           f"the current folder, {tmp_path}, and in the repository, {ROOT})")
    (tmp_path / "scenarios").mkdir()  # a scenario of the user's own is found first
    (tmp_path / "scenarios" / "fleet8.toml").write_text(
        (ROOT / "scenarios" / "quickstart.toml").read_text())
    code, out, _ = _run(capsys, ["check", "scenarios/fleet8.toml"])
    assert code == 0 and "valid scenario 'quickstart'" in out
