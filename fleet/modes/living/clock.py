"""The world clock of a living fleet: ticks of virtual time as publications, a barrier on the
robots' status reports, and the book of what they reported.

Tick t (virtual time t * tick_s) is published to the robots of its roster; the next tick
waits until each of them has published its status for t (its pose published, its own
exchange answered) — so virtual time runs as fast as the robots compute, or at most
`real_time_factor` virtual seconds per wall second. Tick t + 1 lists with each robot of its
roster the cell its status of t said it drives into (`new` for a robot without one: it joins
or comes back), so that a robot knows whom to wait for (docs/fleet.md, "Poses on spatial
keys"). A robot whose liveliness token vanishes leaves the roster (the others drop it from
their view on the same token); a robot that comes alive later (a joiner) enters the roster at
the next tick, and so does one that left and whose token comes back (its host was cut off
from the clock's and the link healed: docs/fleet.md, "Across hosts"), where it resumes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from bus_sim.bus import Bus
from fleet.modes.living.report import Book
from fleet.run.context import RunFailed
from fleet.scenario.living import LivingConfig
from protocol import cells, keys
from protocol import live as lv
from protocol.envelope import Envelope

Hook = Callable[[int, float], None]


class Clock:
    """Drives one living fleet on `bus` (the clock's own identity) from tick 0 to the last."""

    def __init__(self, bus: Bus, f: LivingConfig, robots: list[str], *, timeout_s: float,
                 admissible: set[str] | None = None, before: Hook | None = None,
                 after: Hook | None = None, on_tick: Callable[[], None] | None = None,
                 why: Callable[[str], str] | None = None,
                 book_dir: Path | None = None,
                 on_roster: Callable[[str, str, int], None] | None = None) -> None:
        self.bus, self.f, self.timeout_s = bus, f, timeout_s
        self.why = why or (lambda robot: "")  # what became of a silent robot, for the error
        self.roster = sorted(robots)
        self.admissible = set(admissible) if admissible is not None else set(robots)
        self.before, self.after, self.on_tick = before, after, on_tick
        self.on_roster = on_roster  # ("left" | "back", robot, tick): who left, who came back
        self.book = Book(f.tick_s, book_dir)  # book_dir: its rows go to disk as it goes
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self.gone: set[str] = set()
        self._back: set[str] = set()  # gone, and its token is up again
        self._noted: set[str] = set()  # gone, and said so (on_roster)
        self._left_at: dict[str, int] = {}  # robot -> the first tick it missed
        self._done_t = -1  # the last tick every robot of its roster reported (or left)
        self._status: dict[int, dict[str, lv.StatusReport]] = {}
        self._reported: dict[str, lv.StatusReport] = {}  # the last tick's statuses
        self.t = -1
        self.wall_s = 0.0

    def _on_alive(self, robot: str, alive: bool) -> None:  # a transport thread
        with self._lock:
            if alive:
                self._alive.add(robot)
                if robot in self.gone:
                    self._back.add(robot)
            elif robot in self._alive:
                self._back.discard(robot)
                self._alive.discard(robot)
                self.gone.add(robot)
                # the first tick it is missing from: this one, or the next if this one is done
                self._left_at[robot] = self.t + (self._done_t == self.t)

    def _on_status(self, env: Envelope, body: lv.StatusReport) -> None:
        if body.t >= self.t:
            self._status.setdefault(body.t, {})[env.src] = body

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def admit(self, robot: str) -> None:
        """Take `robot` into the roster from the next tick published."""
        self.admissible.add(robot)
        if robot not in self.roster:
            self.roster = sorted([*self.roster, robot])

    def run(self) -> Book:
        self.bus.subscribe(keys.REPORT, self._on_status, {lv.STATUS})
        self.bus.watch_alive(self._on_alive)
        f = self.f
        wall0 = time.monotonic()
        for t in range(f.ticks):
            t_s, last = t * f.tick_s, t == f.ticks - 1
            self.t = t
            self.bus.stage = t
            if self.before is not None:
                self.before(t, t_s)
            with self._lock:  # back in the roster from this tick: left, token up again
                back = {r for r in self._back if r in self._alive and r in self.admissible}
                self.gone -= back
                self._back -= back
            alive, gone = self.alive(), set(self.gone)
            joiners = {r for r in alive - gone if r in self.admissible}
            left = set(self.roster) & gone - self._noted
            if self.on_roster is not None:
                for r in sorted(left):
                    self.on_roster("left", r, self._left_at.get(r, t))
                for r in sorted(back & self._noted):
                    self.on_roster("back", r, t)
            self._noted = (self._noted | left) - back
            self.roster = sorted((set(self.roster) | joiners) - gone)
            roster = list(self.roster)
            if not roster:  # nobody left to simulate: say why instead of ticking on
                lost = ", ".join(f"{r} ({self.why(r)})" for r in sorted(gone)[:5])
                raise RunFailed(f"tick {t}: every robot of the fleet is gone: {lost}")
            said = {r: s.next_cell for r, s in self._reported.items() if s.t == t - 1}
            self.bus.publish(keys.CLOCK, lv.Tick(t=t, t_s=t_s, roster=roster,
                                                 cells=[said.get(r, cells.NEW) for r in roster],
                                                 last=last))
            if self.after is not None:
                self.after(t, t_s)
            statuses = self._barrier(t, roster)
            self._done_t = t
            self._reported = statuses
            self.book.tick(t, t_s, statuses, roster)
            self._status.pop(t, None)
            if self.on_tick is not None:
                self.on_tick()
            if f.real_time_factor > 0:  # at most rtf virtual seconds per wall second
                ahead = t_s / f.real_time_factor - (time.monotonic() - wall0)
                if ahead > 0:
                    time.sleep(ahead)
        self.wall_s = time.monotonic() - wall0
        return self.book

    def _barrier(self, t: int, roster: list[str]) -> dict[str, lv.StatusReport]:
        """Until every robot of the roster still alive has published its status for tick t."""
        deadline = time.monotonic() + self.timeout_s
        while True:
            have = self._status.get(t, {})
            gone = set(self.gone)
            missing = [r for r in roster if r not in have and r not in gone]
            if not missing:
                return dict(have)
            if time.monotonic() > deadline:
                said = ", ".join(f"{r} ({self.why(r)})" for r in missing[:5])
                raise RunFailed(f"tick {t}: no status within {self.timeout_s:g} s from {said}")
            self.bus.spin_once(timeout=0.05)
