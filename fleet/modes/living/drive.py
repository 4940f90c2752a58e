"""Driving a living fleet: the world clock from the first tick to the last, the scenario's
events (a robot killed mid-tick, a robot joining later), then every robot shut down."""

from __future__ import annotations

import os
import signal
import time
from typing import TYPE_CHECKING, Protocol

from fleet.deploy.launcher import RobotProcess
from fleet.modes.living.clock import Clock
from fleet.modes.living.plan import LivingPlan
from fleet.run.attach import adopt, check_plan, status_of
from fleet.run.context import Group, RunFailed
from fleet.run.presence import process_state

if TYPE_CHECKING:
    from bus_sim.zenoh_bus import ZenohBus
    from fleet.run.context import RunContext


class ClockHolder(Protocol):
    """Where the mode keeps its clock and start-up time (fleet.modes.living.mode.LivingMode)."""

    clock: Clock | None
    started: float
    ready_s: float


class Events:
    """The [living] events: join (spawn, wait for its token: virtual time waits for it) before
    the tick is published; kill (SIGKILL) right after it, while the others work on it."""

    def __init__(self, run: RunContext, group: Group, clock_of: ClockHolder) -> None:
        self.run, self.group, self.mode = run, group, clock_of
        plan: LivingPlan = group.plan
        self.joins = sorted((t, r) for r, t in plan.joins.items())
        self.kills = sorted((t, r) for r, t in plan.kills.items())
        self.killed: set[str] = set()

    def before(self, t: int, t_s: float) -> None:
        while self.joins and self.joins[0][0] <= t_s:
            _, robot = self.joins.pop(0)
            cfg = self.group.plan.configs[robot]
            clock = self.mode.clock
            assert clock is not None
            outside = robot in self.group.plan.outside
            if outside:
                self._await_outside(robot, clock, t_s)
                status = status_of(self.run, robot)
                check_plan(self.run, cfg, status)  # the robot of our plan, not another
                proc: RobotProcess = adopt(self.run, cfg, status)
            else:
                proc = self.run.spawn(cfg)
            self.group.robots.append(cfg)
            self.group.procs.append(proc)
            self.run.wait_ready([proc])
            deadline = time.monotonic() + 30
            while robot not in clock.alive() and time.monotonic() < deadline:
                clock.bus.spin_once(timeout=0.05)  # the clock's own view of its token
            clock.admit(robot)
            self._note("join", robot, t, t_s, pid=proc.pid,
                       **({"by": "outside"} if outside else {}))

    def _await_outside(self, robot: str, clock: Clock, t_s: float) -> None:
        """Virtual time waits (up to timeouts.ready_s) for a robot someone else starts."""
        wait_s = self.run.sc.timeouts.ready_s
        deadline = time.monotonic() + wait_s
        while robot not in clock.alive():
            if time.monotonic() > deadline:
                raise RunFailed(
                    f"{robot} joins from outside at {t_s:g} s of virtual time but its token "
                    f"did not come up within {wait_s:g} s: start it with `fleet robot "
                    f"SCENARIO --id {robot} --run {self.run.run_id} --connect HUB`")
            clock.bus.spin_once(timeout=0.05)

    def after(self, t: int, t_s: float) -> None:
        while self.kills and self.kills[0][0] <= t_s:
            _, robot = self.kills.pop(0)
            proc = next((p for p in self.group.procs if p.id == robot), None)
            if proc is None or proc.exit_code() is not None:
                self._note("kill", robot, t, t_s, pid=None, note="not running")
                continue
            proc.stopped = True  # the scenario's doing, not a crash
            self.killed.add(robot)
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._note("kill", robot, t, t_s, pid=proc.pid)

    def roster(self, kind: str, robot: str, t: int) -> None:
        """The clock's roster changed without an event of ours: a robot left (its token
        vanished: it died, or its host was cut off from ours) or came back (the link healed:
        docs/fleet.md, "Across hosts")."""
        if kind == "left" and robot in self.killed:
            return  # the scenario's kill, noted already
        why = ("its liveliness token vanished" if kind == "left" else
               "its liveliness token came back: in the roster again")
        self._note(kind, robot, t, t * self.run.sc.living.tick_s, note=why)

    def _note(self, kind: str, robot: str, t: int, t_s: float, **extra: object) -> None:
        with self.run.state.lock:
            self.run.state.faults.append({"kind": kind, "robot": robot, "tick": t,
                                          "at_s": t_s, **extra})
        self.run.progress.console.log(f"tick {t} ({t_s:g} s): {kind} {robot}")


def tick_counts(mode: ClockHolder) -> dict[str, int]:
    """What the progress bar shows beside the ticks: encounters ended, exchanges done."""
    book = mode.clock.book if mode.clock is not None else None
    if book is None:
        return {}
    return {"encounters": book.ended, "exchanges": len(book.exchanges)}


def drive(run: RunContext, bus: ZenohBus, group: Group, mode: ClockHolder) -> None:
    """Ticks 0 .. last, then shut every robot that is still running down."""
    f = run.sc.living
    mode.ready_s = time.monotonic() - mode.started
    events = Events(run, group, mode)
    def why(robot: str) -> str:
        return process_state(next((p for p in reversed(group.procs) if p.id == robot), None))

    mode.clock = Clock(bus, f, [c.robot for c in group.robots],
                       timeout_s=run.sc.timeouts.stage_s,
                       admissible=set(group.plan.configs), before=events.before,
                       after=events.after, why=why, book_dir=run.robots_dir,
                       on_tick=lambda: run.progress.advance(**tick_counts(mode)),
                       on_roster=events.roster)
    mode.clock.run()
    bus.stage = f.ticks
    run.shutdown(bus, group)
