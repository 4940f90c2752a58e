"""Faults of a CCL run (docs/reliability.md): kill or stop robots on cue, note how each ended."""

from __future__ import annotations

import os
import signal
import threading

from fleet.deploy import launcher
from fleet.modes.ccl.plan import teachers
from fleet.run.context import Group, RunFailed, RunState
from fleet.scenario import Fault, Scenario


class FaultInjector:
    """Kills or stops robots on cue and writes down how each fault ended."""

    def __init__(self, sc: Scenario, group: Group, state: RunState) -> None:
        self.sc, self.group, self.state = sc, group, state
        self.procs = {p.id: p for p in group.procs}
        self.stopped: list[launcher.RobotProcess] = []
        self.timers: list[threading.Timer] = []

    def for_stage(self, stage: int) -> list[Fault]:
        return [f for f in self.sc.faults if f.stage == stage]

    def _target(self, f: Fault, stage: int) -> launcher.RobotProcess:
        rid = f.robot or teachers(self.group)[stage - 1]
        if rid not in self.procs:
            raise RunFailed(f"fault {f.kind} names unknown robot {rid!r}")
        return self.procs[rid]

    def _hit(self, f: Fault, p: launcher.RobotProcess) -> None:
        if p.exit_code() is not None:
            return
        p.stopped = True  # injected on purpose: its exit is the fault, not a crash
        if f.kind == "kill":
            os.kill(p.pid, signal.SIGKILL)
        else:
            os.kill(p.pid, signal.SIGSTOP)
            self.stopped.append(p)

    def inject(self, faults: list[Fault], stage: int) -> None:
        for f in faults:
            entry = {"kind": f.kind, "stage": stage, "after_s": f.after_s,
                     "robot": self._target(f, stage).id if f.kind in ("kill", "stop") else None}
            with self.state.lock:
                self.state.faults.append(entry)
            if f.kind in ("kill", "stop"):
                p = self._target(f, stage)
                if f.mid_transfer:
                    p.stopped = True  # it will kill itself mid-transfer: no crash
                elif f.after_s:
                    t = threading.Timer(f.after_s, self._hit, (f, p))
                    t.daemon = True
                    t.start()
                    self.timers.append(t)
                else:
                    self._hit(f, p)

    def settle(self, row: dict[str, object]) -> None:
        """Record how the stage ended under each of its faults."""
        with self.state.lock:
            for entry in self.state.faults:
                if entry["stage"] == row["stage"] and "outcome" not in entry:
                    entry.update(outcome=row["outcome"], pseudo_samples=row["pseudo_samples"],
                                 accuracy=row["accuracy"])

    def resume_all(self) -> None:
        """Stopped robots are continued so that they shut down in order."""
        for t in self.timers:
            t.cancel()
        for p in self.stopped:
            if p.exit_code() is None:
                os.kill(p.pid, signal.SIGCONT)
