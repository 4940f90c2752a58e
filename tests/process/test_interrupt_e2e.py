"""Real fleets stopped in the middle of a stage (issue 12, findings 3, 5, 18).

Stage 1 has a `stop` fault: the teacher is SIGSTOPped as the student arrives, so the student is
mid-request, waiting on it, when the supervisor is stopped. Ctrl-C: exit 130, every robot's
ledger and MCAP complete, nothing left running. SIGKILL of the supervisor: the watchdog
continues and stops every robot (the stopped teacher too) with complete logs, and
`fleet merge` assembles the folder.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from recordings.mcap_io import iter_fleet, read_messages
from tests.helpers.fleet_runs import (
    fleet_cmd,
    pid_alive,
    replace_exactly,
    run_fleet,
    small_scenario,
    wait_robot_pids,
)

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]


def _scenario(tmp: Path, name: str) -> Path:
    path = small_scenario(tmp, name=name, teachers=1)
    text = replace_exactly(path.read_text(), "query_s = 60", "query_s = 240")
    path.write_text(text + '\n[[faults]]\nkind = "stop"\nstage = 1\n')
    return path


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


def _start_and_wait_for_the_stop(tmp: Path, name: str):
    out = tmp / name
    proc = subprocess.Popen(fleet_cmd("up", str(_scenario(tmp, name)), "--out", str(out),
                                      "--quiet"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    pids = wait_robot_pids(out, 2)
    deadline = time.monotonic() + 200
    while _state(pids["teacher1"]) != "T":  # stage 1 began: the student waits on it
        assert time.monotonic() < deadline and proc.poll() is None, "stage 1 never began"
        time.sleep(0.1)
    time.sleep(1.0)
    return out, proc, pids


def _logs_complete(out: Path, robots: list[str]) -> None:
    for robot in robots:
        ledger = json.loads((out / "robots" / f"{robot}.ledger.json").read_text())
        msgs, _, complete = read_messages(out / "robots" / f"{robot}.mcap")
        assert complete, f"{robot}'s MCAP is unfinished"
        assert ledger["sent"]["messages"] == len(msgs), robot


def _wait_gone(pids, timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while any(pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if pid_alive(p)]


def test_ctrl_c_during_a_stage_leaves_complete_logs_and_nothing_running(tmp_path):
    out, proc, pids = _start_and_wait_for_the_stop(tmp_path, "ctrlc")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    took = time.monotonic() - t0
    assert proc.returncode == 130, err[-3000:]
    assert _wait_gone(pids.values(), 5) == []
    assert took < 20, f"{took:.1f} s to stop"
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "interrupted"
    # Every robot ended by SIGTERM through its own finally (143), none SIGKILLed (-9).
    assert {r["id"]: r["exit_code"] for r in res["robots"]} == {"student0": 143,
                                                                "teacher1": 143}
    _logs_complete(out, ["student0", "teacher1", "supervisor"])
    assert res["mcap"]["incomplete_parts"] == []
    assert "interrupted" in err and f"run folder: {out}" in err


def test_supervisor_sigkill_with_a_stopped_teacher_then_fleet_merge(tmp_path):
    out, proc, pids = _start_and_wait_for_the_stop(tmp_path, "killed")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    # The watchdog continues the stopped teacher and terminates both robots.
    assert _wait_gone(pids.values(), 30) == [], "robots outlived their supervisor"
    assert not (out / "results.json").exists() and not (out / "fleet.mcap").exists()
    _logs_complete(out, ["student0", "teacher1"])
    assert "SIGTERM + SIGCONT" in (out / "watchdog.log").read_text()
    # The supervisor's own log, unfinished, still holds every request it sent.
    sup, _, complete = read_messages(out / "robots" / "supervisor.mcap")
    assert not complete and len(sup) >= 2  # stage 0 evaluation and the stage 1 encounter
    merged = run_fleet("merge", str(out))
    assert merged.returncode == 0, merged.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "killed" and res["assembled_by"] == "fleet merge"
    stages = [s["stage"] for s in res["stages"]]
    # Stage 0 was reported; stage 1 was reported only if the student, once its teacher was
    # gone, finished the stage before it handled its own SIGTERM — with nothing learnt.
    assert stages in ([0], [0, 1])
    assert all(s["outcome"].startswith("BusUnavailable") for s in res["stages"][1:])
    assert any("supervisor" in g and "ended early" in g for g in res["gaps"])
    assert any("supervisor: no ledger" in g for g in res["gaps"])
    topics = {m.topic for m in iter_fleet(out / "fleet.mcap")}
    assert any(t.endswith("/student0/control") for t in topics)
    again = run_fleet("merge", str(out))
    assert again.returncode == 2 and "assembled already" in again.stderr
