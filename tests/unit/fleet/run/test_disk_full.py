"""A full disk while the run folder is assembled (issue 12, finding 11): no traceback, no
truncated fleet.mcap or results.json (each is written beside and renamed), no leftovers, and an
error that says what was not written. ENOSPC is injected for the unit tests; the end-to-end
test fills a real 256 KiB tmpfs (root only)."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

import fleet.run.results
import recordings.mcap_io
from agents.config import RobotConfig
from fleet import scenario as sc
from fleet.cli import main as cli
from fleet.run.context import RunState
from fleet.run.results import ResultsNotWritten, write_results
from tests.helpers.paths import ROOT

GOLDEN = ROOT / "recordings" / "golden" / "ccl_small.mcap"
SCENARIO = sc.parse(sc.default_text())


def _killed_run(run: Path) -> None:
    """A run folder as a SIGKILLed supervisor leaves it: configs and robot logs only."""
    robots = run / "robots"
    robots.mkdir(parents=True)
    (run / "scenario.toml").write_text(sc.default_text())
    cfg = RobotConfig(run="golden-ccl-small", robot="student0", role="student", index=0,
                      hub="", out_dir=str(robots), seed=0, session="2012-01-08")
    (robots / "student0.config.json").write_text(cfg.model_dump_json())
    shutil.copyfile(GOLDEN, robots / "student0.mcap")


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_merge_on_a_full_disk_keeps_the_previous_fleet_mcap(tmp_path, monkeypatch):
    _killed_run(tmp_path)
    (tmp_path / "fleet.mcap").write_bytes(b"the previous, complete recording")
    monkeypatch.setattr(recordings.mcap_io.McapLog, "write", _enospc)
    state = RunState("golden-ccl-small", tmp_path)
    state.status = "ok"
    res = write_results(SCENARIO, sc.default_text(), state)
    assert (tmp_path / "fleet.mcap").read_bytes() == b"the previous, complete recording"
    assert not list(tmp_path.glob("*.partial"))
    assert res["status"] == "failed" and res["mcap"]["path"] is None
    assert "fleet.mcap not written: No space left on device" in res["failures"][0]["error"]
    assert json.loads((tmp_path / "results.json").read_text())["status"] == "failed"


def test_results_on_a_full_disk_keep_the_previous_results(tmp_path, monkeypatch):
    _killed_run(tmp_path)
    (tmp_path / "results.json").write_text('{"status": "previous"}')
    real = fleet.run.results.replace_durably

    def full_for_results(tmp, out):
        if out.name == "results.json":
            _enospc()
        real(tmp, out)

    monkeypatch.setattr(fleet.run.results, "replace_durably", full_for_results)
    state = RunState("golden-ccl-small", tmp_path)
    with pytest.raises(ResultsNotWritten, match="results.json not written: No space left"):
        write_results(SCENARIO, sc.default_text(), state)
    assert json.loads((tmp_path / "results.json").read_text()) == {"status": "previous"}
    assert not list(tmp_path.glob("*.partial"))


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_fleet_merge_on_a_real_full_disk(tmp_path, capsys):
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)]
                      ).returncode != 0:
        pytest.skip("cannot mount tmpfs here")
    try:
        run = disk / "run"
        _killed_run(run)
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        filler = disk / "filler"
        filler.write_bytes(b"\0" * (free - 4096))  # room for less than the merged log
        assert cli.main(["merge", str(run)]) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err and "No space left on device" in err
        assert not (run / "fleet.mcap").exists() and not list(run.glob("*.partial"))
        assert (run / "robots" / "student0.mcap").read_bytes() == GOLDEN.read_bytes()
        filler.unlink()  # room again: the same command now assembles the run
        assert cli.main(["merge", str(run)]) == 0
        res = json.loads((run / "results.json").read_text())
        assert res["status"] == "killed" and res["mcap"]["messages"] > 0
    finally:
        subprocess.run(["umount", str(disk)], check=True)
