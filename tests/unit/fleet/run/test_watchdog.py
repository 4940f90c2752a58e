"""Every robot dies with its supervisor, stopped or not (issue 12, finding 5): a parent-death
signal cannot act on a SIGSTOPped process, so the run's watchdog continues it and terminates
it (then SIGKILLs what ignores SIGTERM). Stand-in robots keep this test at a few seconds; the
real fleet case is in tests/process/test_interrupt_e2e.py."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from tests.helpers.fleet_runs import pid_alive

# A stand-in robot: its command line carries `agents.run` (the watchdog signals nothing else);
# on SIGTERM it finishes its "logs" and exits, unless told to ignore SIGTERM.
ROBOT = textwrap.dedent("""
    import pathlib, signal, sys, time
    def done(*_):
        pathlib.Path(sys.argv[1]).write_text("logs finished")
        sys.exit(0)
    signal.signal(signal.SIGTERM, signal.SIG_IGN if sys.argv[2] == "stubborn" else done)
    time.sleep(600)
""")

SUPERVISOR = textwrap.dedent("""
    import os, signal, subprocess, sys, time
    from pathlib import Path
    from fleet.run.watchdog import Watchdog
    tmp = Path(sys.argv[1])
    dog = Watchdog(2.0, tmp / "watchdog.log")
    pids = []
    for name in ("stopped", "stubborn", "plain"):
        p = subprocess.Popen([sys.executable, "-c", sys.argv[2], str(tmp / name), name,
                              "agents.run"], start_new_session=True)
        dog.watch(p.pid)
        pids.append(p.pid)
    time.sleep(0.5)
    os.kill(pids[0], signal.SIGSTOP)
    print(" ".join(map(str, pids + [dog.proc.pid])), flush=True)
    if sys.argv[3] == "orderly":
        dog.close()
        print("closed", flush=True)
    time.sleep(600)
""")


def _supervisor(tmp_path, how: str):
    sup = subprocess.Popen([sys.executable, "-c", SUPERVISOR, str(tmp_path), ROBOT, how],
                           stdout=subprocess.PIPE, text=True)
    *robots, dog = map(int, sup.stdout.readline().split())
    return sup, robots, dog


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().rsplit(")", 1)[1].split()[0]


def _wait_gone(pids, timeout_s):
    deadline = time.monotonic() + timeout_s
    while any(pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if pid_alive(p)]


def test_supervisor_sigkill_stops_every_robot_even_a_stopped_one(tmp_path):
    sup, robots, dog = _supervisor(tmp_path, "kill")
    try:
        deadline = time.monotonic() + 5
        while _state(robots[0]) != "T":  # really stopped
            assert time.monotonic() < deadline
            time.sleep(0.05)
        t0 = time.monotonic()
        sup.send_signal(signal.SIGKILL)
        sup.wait()
        assert _wait_gone(robots + [dog], 15) == []
        took = time.monotonic() - t0
        # The stopped one was continued and finished its logs; the stubborn one was killed
        # after the 2 s grace.
        assert (tmp_path / "stopped").read_text() == "logs finished"
        assert (tmp_path / "plain").read_text() == "logs finished"
        assert not (tmp_path / "stubborn").exists()
        log = (tmp_path / "watchdog.log").read_text()
        assert "SIGTERM + SIGCONT" in log and "SIGKILL" in log and took < 10
    finally:
        sup.kill()
        sup.wait()
        for p in robots:
            if pid_alive(p):
                os.kill(p, signal.SIGKILL)


def test_an_orderly_supervisor_dismisses_its_watchdog(tmp_path):
    sup, robots, dog = _supervisor(tmp_path, "orderly")
    try:
        assert sup.stdout.readline().strip() == "closed"
        assert _wait_gone([dog], 5) == []
        sup.send_signal(signal.SIGKILL)
        sup.wait()
        time.sleep(1.0)
        assert all(pid_alive(p) for p in robots)  # a dismissed watchdog touches nothing
        assert not (tmp_path / "watchdog.log").exists()
    finally:
        sup.kill()
        sup.wait()
        for p in robots:
            os.kill(p, signal.SIGKILL)


def test_a_robot_is_recognised_right_after_its_spawn():
    # Popen returns while the child may still be inside execve, its command line empty for a
    # moment: the watchdog must look again, not drop the robot (it missed 4 in 40 here, and
    # then a stopped teacher outlived its SIGKILLed supervisor).
    from fleet.run.watchdog import _pidfd

    missed = 0
    for _ in range(40):
        p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)", "agents.run"],
                             start_new_session=True, stdin=subprocess.DEVNULL)
        fd = _pidfd(p.pid)
        missed += fd is None
        if fd is not None:
            os.close(fd)
        p.kill()
        p.wait()
    assert missed == 0
