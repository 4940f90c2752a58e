"""How a run ends is always said (issue 12, findings 12, 13, 14): results.json never says
"running" after a crash; a silent robot is named with what happened to it (it exited, its
liveliness token went away, it is stopped), not "no reply within 900 s"; --quiet still says
why a run failed, and "run folder: X" only for a folder the run holds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from agents.config import RobotConfig
from bus_sim.bus import BusUnavailable
from fleet import scenario as sc
from fleet.deploy.launcher import RobotProcess
from fleet.run.context import SUPERVISOR, Group, RunFailed, RunState
from fleet.run.lifecycle import FleetRun
from fleet.run.presence import Ready, why_silent
from fleet.run.results import write_results

SCENARIO = sc.parse(sc.default_text())


@dataclass
class FakeMode:
    """A mode without robots whose driver does `drive_does`."""

    drive_does: BaseException | None = None
    groups_do: BaseException | None = None

    def groups(self, run):
        if self.groups_do is not None:
            raise self.groups_do
        return [Group(SUPERVISOR, [], None)]

    def prepare(self, run):
        pass

    def wave(self, run):
        return 1

    def total_stages(self, groups):
        return 0

    def drive(self, run, bus, group):
        if self.drive_does is not None:
            raise self.drive_does

    def record(self, run, robot, reply):
        pass

    def check(self, run):
        pass

    def outputs(self, run):
        pass

    def table_rows(self, run, results):
        return []

    def sections(self, run):
        return {}

    def report(self, run):
        pass


def _run(tmp_path, mode, quiet=True):
    return FleetRun(SCENARIO, sc.default_text(), tmp_path / "run", mode, quiet=quiet)


def test_a_crash_is_written_as_crashed_never_running(tmp_path, capsys):
    code = _run(tmp_path, FakeMode(groups_do=ZeroDivisionError("planning bug"))).execute()
    assert code == 1
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert res["status"] == "crashed"
    assert "ZeroDivisionError: planning bug" in res["failures"][0]["error"]
    assert "Traceback" in res["traceback"]  # kept for the bug report
    err = capsys.readouterr().err
    assert "crashed: ZeroDivisionError: planning bug" in err and "Traceback" not in err


def test_quiet_still_says_why_the_run_failed(tmp_path, capsys):
    code = _run(tmp_path, FakeMode(drive_does=RunFailed("teacher1 exited with code 1"))).execute()
    assert code == 1
    err = capsys.readouterr().err
    assert "failed: teacher1 exited with code 1" in err
    assert f"run folder: {tmp_path / 'run'}" in err and (tmp_path / "run").is_dir()


def test_a_refused_folder_is_not_called_the_run_folder(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "old").write_text("x")
    assert _run(tmp_path, FakeMode()).execute() == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "run folder:" not in err


def _config(robot: str) -> RobotConfig:
    return RobotConfig(run="r1", robot=robot, role="teacher", index=1, hub="", out_dir="",
                       seed=0, session="2012-01-08")


def _proc(tmp_path, robot: str, code: str) -> RobotProcess:
    log = tmp_path / f"{robot}.log"
    with open(log, "wb") as fh:
        popen = subprocess.Popen([sys.executable, "-c", code], stdout=fh, stderr=fh)
    return RobotProcess(_config(robot), popen, log)


def test_a_dead_robot_is_named_with_its_exit_code_and_log(tmp_path):
    p = _proc(tmp_path, "dsi1", "import sys; print('loading session 3', flush=True); "
              "sys.exit(3)")
    p.popen.wait()
    why = why_silent("dsi1", p, Ready(), time.monotonic(), 900.0, "no reply within 900 s")
    assert "dsi1 exited with code 3" in why and "loading session 3" in why
    assert "900" not in why


def test_a_killed_robot_is_named_with_its_signal(tmp_path):
    p = _proc(tmp_path, "teacher2", "import time; time.sleep(60)")
    os.kill(p.pid, signal.SIGKILL)
    why = why_silent("teacher2", p, Ready(), time.monotonic(), 60.0, "no reply within 60 s")
    assert "exited with code -9 (SIGKILL)" in why


def test_a_vanished_token_and_a_stopped_robot(tmp_path):
    p = _proc(tmp_path, "teacher3", "import time; time.sleep(60)")
    try:
        ready = Ready()
        t0 = time.monotonic()
        ready.on_change("teacher3", True)
        ready.on_change("teacher3", False)
        why = why_silent("teacher3", p, ready, t0, 60.0, "no reply")
        assert "liveliness token disappeared" in why and "running" in why
        os.kill(p.pid, signal.SIGSTOP)
        time.sleep(0.1)
        why = why_silent("teacher3", p, Ready(), t0 - 10, 5.0, "no reply within 5 s")
        assert "within 5 s" in why and "stopped (SIGSTOP)" in why
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.popen.wait()


class _DeadBus:
    def request(self, robot, endpoint, body, *, timeout):
        raise BusUnavailable(f"no reply from fleet/r1/{robot}/{endpoint} within {timeout:g} s")


def test_a_request_to_a_dead_robot_says_it_died(tmp_path):
    run = _run(tmp_path, FakeMode())
    p = _proc(tmp_path, "dsi0", "import sys; sys.exit(1)")
    p.popen.wait()
    run.state.robots.append(p)
    from protocol import dsi, keys

    with pytest.raises(RunFailed) as ei:
        run.request(_DeadBus(), "dsi0", keys.CONTROL, dsi.DsiEvaluate(expect={}), 900.0)
    assert "dsi0 exited with code 1" in str(ei.value) and "900" not in str(ei.value)


def test_an_encounter_with_a_dead_teacher_names_its_death(tmp_path):
    robots = tmp_path / "run" / "robots"
    robots.mkdir(parents=True)
    p = _proc(robots, "teacher2", "import time; time.sleep(60)")
    os.kill(p.pid, signal.SIGKILL)
    p.popen.wait()
    state = RunState("r1", tmp_path / "run")
    state.robots.append(p)
    state.stages.append({"stage": 2, "teacher": "teacher2", "outcome":
                         "BusUnavailable: no reply from fleet/r1/teacher2/program within 60 s"})
    res = write_results(SCENARIO, sc.default_text(), state)
    assert res["encounters"][0]["cause"] == "teacher2 exited with code -9 (SIGKILL)"
