"""What the fleet lifecycle leans on: signals, the robots' presence, why a robot is silent."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from fleet import launcher
from fleet.results import exit_text
from fleet.run_types import EXIT_OK, Interrupted

if TYPE_CHECKING:
    from fleet.run import FleetRun


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)


class Signals:
    """SIGINT/SIGTERM raise Interrupted while armed; ignored while the logs are finished."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.old = {s: signal.signal(s, _raise_interrupted) for s in self.SIGNALS}

    def arm(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, _raise_interrupted)

    def ignore(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_IGN)  # finish the logs even on a second Ctrl-C

    def restore(self) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)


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
    """`stopped` for a SIGSTOPped process, else `running` (from /proc)."""
    try:
        letter = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "running"
    return "stopped (SIGSTOP)" if letter in "Tt" else "running"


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
    if proc is not None and proc.exit_code() is not None:
        tail = proc.log_tail(1).strip()
        return (f"{robot} exited with code {exit_text(proc.exit_code())} {elapsed:.1f} s into "
                f"the request" + (f"; its log ends: {tail[-300:]}" if tail else ""))
    gone = ready.gone_since(robot)
    state = _state(proc.pid) if proc is not None else "not a process of this run"
    if gone is not None and gone >= started - 1.0:
        return (f"{robot}'s liveliness token disappeared {max(0.0, gone - started):.1f} s into "
                f"the request (its process is {state})")
    if elapsed < 0.9 * timeout:
        return f"{robot} did not answer: nothing replied ({elapsed:.1f} s, process {state})"
    return f"{robot} did not answer within {timeout:g} s (its process is {state}): {detail}"


def say_outcome(run: FleetRun, results: dict[str, Any] | None, code: int) -> None:
    """The terminal summary; failures and the folder are said even with --quiet."""
    if results is not None:
        try:
            run.progress.finish({**results, "stages": run.mode.table_rows(run, results)},
                                 run.out_dir / "fleet.mcap")
            run.mode.report(run)
        except Exception as e:  # noqa: BLE001 - the display must not hide the outcome
            print(f"fleet: could not show the results: {type(e).__name__}: {e}",
                  file=sys.stderr)
    if run.progress.console.quiet and code != EXIT_OK:
        for f in run.state.failures:
            what = f.get("error") or f"exited with code {f.get('exit_code')}"
            who = f"{f['robot']}: " if f.get("robot") else ""
            print(f"fleet: {run.state.status}: {who}{what}"[:2000], file=sys.stderr)
        if run.state.status == "interrupted":
            print("fleet: interrupted", file=sys.stderr)
    print(f"run folder: {run.out_dir}", file=sys.stderr)
