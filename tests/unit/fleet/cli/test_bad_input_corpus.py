"""A corpus of bad inputs through every command: a one-line error, the documented exit code,
no traceback, nothing started (issue 12). In-process through `fleet.cli.main.main`, except the
inputs that could hang or exhaust memory before the fix, which run in a guarded subprocess."""

from __future__ import annotations

import fcntl
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fleet import scenario as sc
from fleet.cli import main as cli
from fleet.run import lifecycle as run
from recordings.mcap_io import McapLog
from tests.helpers.fleet_runs import replace_exactly
from tests.helpers.paths import ROOT

GOLDEN = ROOT / "recordings" / "golden" / "ccl_small.mcap"
QUICK = sc.default_text()
MAX_MESSAGE = 600  # characters: an error names the problem, it does not echo the input


def _toml(tmp: Path, text: str, name: str = "bad.toml") -> str:
    path = tmp / name
    path.write_text(text)
    return str(path)


def _sub(old: str, new: str) -> str:
    return replace_exactly(QUICK, old, new)


# (id, scenario text) — each must be refused by `fleet check` and `fleet up` with exit 2.
BAD_SCENARIOS = [
    ("invalid-toml", 'name = "x"\nseed = [\n'),
    ("empty-file", ""),
    ("deep-nesting", "a = " + "[" * 50_000 + "]" * 50_000 + "\n"),
    ("inf-bandwidth", QUICK + "\n[link]\nbandwidth_bps = inf\n"),
    ("nan-loss", QUICK + "\n[link]\nloss = nan\n"),
    ("huge-bandwidth", QUICK + "\n[link]\nbandwidth_bps = 1e300\n"),
    ("huge-timeout", _sub("stage_s = 900", "stage_s = 1e300")),
    ("negative-budget", QUICK + '\n[sweep]\nstrategies = ["rr"]\nn = [2]\nbudgets_bytes = [-5]\n'),
    ("bool-seed", _sub("seed = 0", "seed = true")),
    ("string-teachers", _sub("teachers = 3 ", 'teachers = "3" ')),
    ("float-n", _sub("n = 10 ", "n = 10.0 ")),
    ("date-value", _sub("seed = 0", "seed = 1979-05-27")),
    ("long-name", _sub('name = "quickstart"', f'name = "{"n" * 60}"')),
    ("huge-name", _sub('name = "quickstart"', f'name = "{"n" * 900_000}"')),
    ("fault-no-stage", QUICK + '\n[[faults]]\nkind = "stop"\nstage = 7\n'),
    ("fault-unknown-robot", QUICK + '\n[[faults]]\nkind = "kill"\nstage = 1\nrobot = "teacher9"\n'),
    ("fault-useless-field", QUICK + '\n[[faults]]\nkind = "duplicate"\nstage = 1\nloss = 0.2\n'),
    ("encounter-no-stage", QUICK + "\n[[encounters]]\nstage = 9\nbandwidth_bps = 1000\n"),
    ("features-missing", _sub("grid_size = 10", 'grid_size = 10\nsource = "features"\n'
                              'features_path = "/nonexistent/features.npz"')),
    ("features-fifo-like", _sub("grid_size = 10", 'grid_size = 10\nsource = "features"\n'
                                'features_path = "/dev/zero"')),
    ("nclt-root-missing", _sub("grid_size = 10", 'grid_size = 10\nsource = "nclt"\n'
                               'nclt_root = "/nonexistent"')),
]


@pytest.fixture(autouse=True)
def _nothing_starts(monkeypatch, tmp_path):
    """A refused input must never reach the fleet lifecycle (no hub, no robot)."""
    def started(self):
        raise AssertionError("a fleet was started for bad input")

    monkeypatch.setattr(run.FleetRun, "_execute", started)
    monkeypatch.chdir(tmp_path)  # a default runs/ folder would land here


def _refused(capsys, argv: list[str], code: int = 2) -> str:
    got = cli.main(argv)
    err = capsys.readouterr().err
    assert got == code, f"{argv}: exit {got}, stderr {err[-2000:]}"
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"{argv}: not one line: {err[-2000:]}"
    assert lines[0].startswith("fleet") and len(lines[0]) < MAX_MESSAGE, lines[0][:2000]
    return lines[0]


@pytest.mark.parametrize(("case", "text"), BAD_SCENARIOS, ids=[c for c, _ in BAD_SCENARIOS])
@pytest.mark.parametrize("command", ["check", "up"])
def test_bad_scenarios_are_refused_in_one_line(tmp_path, capsys, command, case, text):
    out = tmp_path / "run"
    argv = [command, _toml(tmp_path, text)] + (["--out", str(out)] if command == "up" else [])
    _refused(capsys, argv)
    assert not out.exists()


def test_scenario_paths_that_are_not_scenario_files(tmp_path, capsys):
    (tmp_path / "dir.toml").mkdir()
    (tmp_path / "big.toml").write_bytes(b"#" * (2 * 1024 * 1024))
    (tmp_path / "latin1.toml").write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    os.mkfifo(tmp_path / "fifo.toml")
    for path, needle in ((tmp_path / "nope.toml", "No such file"),
                         (tmp_path / "dir.toml", "a directory"),
                         (tmp_path / "big.toml", "over the"),
                         (tmp_path / "latin1.toml", "not UTF-8"),
                         (tmp_path / "fifo.toml", "a FIFO"),
                         (Path("/dev/null"), "character device")):
        for command in ("check", "up"):
            assert needle in _refused(capsys, [command, str(path)])


def test_bad_credential_is_refused_before_anything_starts(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FLEET_SECRET", "two\nlines")
    for command in ("check", "up"):
        assert "FLEET_SECRET" in _refused(capsys, [command, "--out", str(tmp_path / "r")]
                                          if command == "up" else [command])


@pytest.mark.parametrize("only", ["", ",", "strategy=rr,,n=10", "n=", "strategy=telepathy",
                                  "n=999", "colour=red", "n=10,n=999"])
def test_only_that_selects_nothing_or_holds_empty_items(tmp_path, capsys, only):
    text = QUICK + '\n[sweep]\nstrategies = ["rr", "us"]\nn = [2, 10]\nscenarios = [0]\n'
    _refused(capsys, ["up", _toml(tmp_path, text), "--only", only,
                      "--out", str(tmp_path / "r")])


def test_out_that_cannot_be_a_run_folder(tmp_path, capsys):
    scenario = _toml(tmp_path, QUICK, "ok.toml")
    (tmp_path / "file").write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "results.json").write_text("{}")
    busy = tmp_path / "busy"
    busy.mkdir()
    fd = os.open(busy / ".fleet.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        for out, needle in ((tmp_path / "file", "is a file"),
                            (tmp_path / "file" / "sub", "cannot create"),
                            (Path("/proc/fleet-run"), "cannot create"),
                            (full, "not empty"),
                            (busy, "in use")):
            assert needle in _refused(capsys, ["up", scenario, "--out", str(out)])
    finally:
        os.close(fd)
    assert (full / "results.json").read_text() == "{}"  # untouched


def test_rerun_save_that_cannot_be_written_or_would_overwrite(tmp_path, capsys):
    scenario = _toml(tmp_path, QUICK, "ok.toml")
    (tmp_path / "old.rrd").write_text("a previous view")
    for rrd, needle in ((Path("/proc/nope/live.rrd"), "does not exist"),
                        (tmp_path / "old.rrd", "exists")):
        assert needle in _refused(capsys, ["up", scenario, "--out", str(tmp_path / "r"),
                                           "--rerun-save", str(rrd)])
    assert (tmp_path / "old.rrd").read_text() == "a previous view"
    assert not (tmp_path / "r").exists()


def test_run_id_that_is_not_an_id(tmp_path, capsys):
    line = _refused(capsys, ["up", _toml(tmp_path, QUICK), "--run-id", "a/" + "b" * 10_000,
                             "--out", str(tmp_path / "r")])
    assert "run id" in line


# --- recordings ---------------------------------------------------------------------------

def _recordings(tmp: Path) -> dict[str, Path]:
    """Recordings that report/replay/view must refuse, by name."""
    data = GOLDEN.read_bytes()
    paths = {"missing": tmp / "missing.mcap", "directory": tmp / "dir.mcap",
             "empty": tmp / "empty.mcap", "garbage": tmp / "garbage.mcap",
             "magic-then-garbage": tmp / "magic.mcap", "truncated": tmp / "truncated.mcap",
             "fifo": tmp / "fifo.mcap", "device": Path("/dev/null")}
    paths["directory"].mkdir()
    paths["empty"].write_bytes(b"")
    paths["garbage"].write_bytes(os.urandom(4096))
    paths["magic-then-garbage"].write_bytes(b"\x89MCAP0\r\n" + os.urandom(4096))
    paths["truncated"].write_bytes(data[: len(data) // 2])
    os.mkfifo(paths["fifo"])
    return paths


RECORDINGS = ["missing", "directory", "empty", "garbage", "magic-then-garbage", "truncated",
              "fifo", "device"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", RECORDINGS)
@pytest.mark.parametrize("command", ["report", "replay"])
def test_unreadable_recordings(tmp_path, capsys, command, name):
    path = _recordings(tmp_path)[name]
    _refused(capsys, [command, str(path)])


def _fleet_mcap(path: Path, fleet: dict[str, str]) -> Path:
    log = McapLog(path)
    log.metadata("fleet", fleet)
    log.close()
    return path


def test_recordings_that_are_not_replayable(tmp_path, capsys):
    good = sc.default_text()
    cases = {
        "no-fleet-record": _fleet_mcap(tmp_path / "a.mcap", {}),
        "invalid-scenario": _fleet_mcap(tmp_path / "b.mcap", {"scenario": "name = 3",
                                                              "run_id": "r1"}),
        "huge-scenario-name": _fleet_mcap(tmp_path / "c.mcap", {
            "scenario": f'name = "{"x" * 1_000_000}"', "run_id": "r1"}),
        "bad-run-id": _fleet_mcap(tmp_path / "d.mcap", {"scenario": good,
                                                        "run_id": "a/b"}),
    }
    for path in cases.values():
        _refused(capsys, ["replay", str(path)])
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("x")
    assert "not empty" in _refused(capsys, ["replay", str(GOLDEN), "--out", str(full)])


# --- fleet merge --------------------------------------------------------------------------

def test_merge_refuses_what_is_not_a_killed_run(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty").mkdir()
    bad = tmp_path / "badcfg"
    (bad / "robots").mkdir(parents=True)
    (bad / "scenario.toml").write_text(QUICK)
    (bad / "robots" / "x.config.json").write_text("{not json")
    noone = tmp_path / "noone"
    (noone / "robots").mkdir(parents=True)
    (noone / "scenario.toml").write_text(QUICK)
    for path, needle in ((tmp_path / "missing", "does not exist"), (tmp_path / "file", "a file"),
                         (tmp_path / "empty", "not a run folder"),
                         (bad, "not a robot config"), (noone, "no robot configs")):
        assert needle in _refused(capsys, ["merge", str(path)])
    busy = tmp_path / "busy"
    shutil.copytree(noone, busy)
    fd = os.open(busy / ".fleet.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        assert "in use" in _refused(capsys, ["merge", str(busy)])
    finally:
        os.close(fd)


# --- fleet view and fleet export -------------------------------------------------------------

@pytest.mark.parametrize("command", ["view", "export"])
@pytest.mark.parametrize("name", ["missing", "truncated", "garbage"])
def test_view_and_export_unreadable_recordings(tmp_path, capsys, name, command):
    extra = ["--json"] if command == "export" else []
    _refused(capsys, [command, str(_recordings(tmp_path)[name]), *extra,
                      "-o", str(tmp_path / "x.out")])


@pytest.mark.parametrize("command", ["view", "export"])
def test_view_and_export_never_overwrite_their_input(tmp_path, capsys, command):
    rec = tmp_path / "fleet.mcap"
    shutil.copyfile(GOLDEN, rec)
    extra = ["--json"] if command == "export" else []
    _refused(capsys, [command, str(rec), *extra, "-o", str(rec)])
    assert rec.read_bytes() == GOLDEN.read_bytes()


# --- inputs that stream forever: a guarded subprocess ---------------------------------------

def _guarded(*args: str) -> subprocess.CompletedProcess[str]:
    def limit() -> None:  # before the fix `fleet check /dev/zero` grew to 23 GB in 20 s
        resource.setrlimit(resource.RLIMIT_AS, (6 << 30, 6 << 30))

    return subprocess.run([sys.executable, "-m", "fleet.cli.main", *args], capture_output=True,
                          text=True, timeout=60, preexec_fn=limit)


@pytest.mark.timeout(200)
@pytest.mark.parametrize("argv", [["check", "/dev/zero"], ["up", "/dev/zero"],
                                  ["report", "/dev/zero"], ["replay", "/dev/zero"],
                                  ["view", "/dev/zero", "-o", "/tmp/never-written.rrd"]],
                         ids=lambda a: a[0])
def test_endless_files_are_refused_without_reading_them(argv):
    proc = _guarded(*argv)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "character device" in proc.stderr
