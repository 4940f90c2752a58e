"""The robots' presence as the hub sees it, and why a robot that sent no reply is silent."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from fleet.deploy import launcher
from fleet.deploy.launcher import exit_text
from fleet.deploy.zygote import ZygoteChild


class Ready:
    """Robots whose liveliness token is up, as the hub sees them, and when each went away."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        self.gone: dict[str, float] = {}  # robot -> monotonic time its token disappeared

    def on_change(self, robot: str, alive: bool) -> None:
        with self.lock:
            if alive:
                self.alive.add(robot)
                self.gone.pop(robot, None)
            elif robot in self.alive:
                self.alive.discard(robot)
                self.gone[robot] = time.monotonic()

    def snapshot(self) -> set[str]:
        with self.lock:
            return set(self.alive)

    def gone_since(self, robot: str) -> float | None:
        with self.lock:
            return self.gone.get(robot)


def _state(pid: int) -> str:
    """What /proc says of a robot's process: running, stopped (SIGSTOP), exited or gone."""
    try:
        letter = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "gone"
    if letter == "Z":
        return "exited (not yet reaped)"
    return "stopped (SIGSTOP)" if letter in "Tt" else "running"


def _zygote_note(proc: launcher.RobotProcess | None) -> str:
    """`; the zygote that forked it died (...)` when that is why a forked robot is gone."""
    child = proc.popen if proc is not None else None
    z = child.zygote.proc if isinstance(child, ZygoteChild) else None
    if z is None or z.poll() is None:
        return ""
    return (f"; the zygote that forked it (pid {z.pid}) exited with code "
            f"{exit_text(z.poll())}, and its robots with it")


def process_state(proc: launcher.RobotProcess | None) -> str:
    """One phrase for what became of a robot's process: its exit code, stopped, gone, running
    (and its zygote's death, when that is the cause)."""
    if proc is None:
        return "not a process of this run"
    code = proc.exit_code()
    state = f"exited with code {exit_text(code)}" if code is not None else _state(proc.pid)
    return f"its process {state}{_zygote_note(proc)}"


def why_silent(robot: str, proc: launcher.RobotProcess | None, ready: Ready, started: float,
               timeout: float, detail: str) -> str:
    """What happened to a robot that sent no reply: it exited (code, log), its liveliness
    token went away, or it is alive and did not answer in time (stopped, perhaps)."""
    elapsed = time.monotonic() - started
    if proc is not None and proc.exit_code() is None and elapsed < timeout:
        # The reply may have been lost because the process is dying: give it a moment.
        deadline = time.monotonic() + 1.0
        while proc.exit_code() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    zygote = _zygote_note(proc)
    if proc is not None and proc.exit_code() is not None:
        tail = proc.log_tail(1).strip()
        return (f"{robot} exited with code {exit_text(proc.exit_code())} {elapsed:.1f} s into "
                f"the request{zygote}" + (f"; its log ends: {tail[-300:]}" if tail else ""))
    gone = ready.gone_since(robot)
    state = _state(proc.pid) if proc is not None else "not a process of this run"
    if gone is not None and gone >= started - 1.0:
        return (f"{robot}'s liveliness token disappeared {max(0.0, gone - started):.1f} s into "
                f"the request (its process is {state}){zygote}")
    if elapsed < 0.9 * timeout:
        return f"{robot} did not answer: nothing replied ({elapsed:.1f} s, process {state})"
    return f"{robot} did not answer within {timeout:g} s (its process is {state}): {detail}"
