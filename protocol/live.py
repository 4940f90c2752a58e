"""Living-fleet messages: the world clock's ticks, every robot's pose and its report per tick.

All three are publications (docs/protocol.md, "Publications"): the clock puts a `clock.tick`
on `fleet/<run>/clock/clock`; each robot puts its `pose.report` on `fleet/<run>/<robot>/pose`
and, once its own exchanges of the tick are answered, its `status.report` on
`fleet/<run>/<robot>/report`. Knowledge itself still travels as queries (`program.query`,
`cpm.query`) between the two robots of an encounter. Positions are metres in the NCLT local
frame (x north, y east), virtual time is seconds since the simulation started.
"""

from __future__ import annotations

import math

import msgspec

# CLOCK_ROBOT: the sender id of the world clock's ticks (a supervisor identity, protocol.keys)
from protocol import cells
from protocol.keys import CLOCK_ROBOT, check_id  # noqa: F401 - CLOCK_ROBOT is read from here
from protocol.messages import MAX_CLASSES, Body, Count, register

TICK = "clock.tick"
POSE = "pose.report"
STATUS = "status.report"

MAX_ROSTER = 1024  # robots in one living fleet
MAX_RECORDS = 4096  # exchange / encounter records in one status
MAX_HOPS = MAX_ROSTER  # a class travels at most once through every robot


def _finite(owner: object, *names: str) -> None:
    for name in names:
        v = getattr(owner, name)
        if not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number")


def _classes(classes: list[int], num_classes: int) -> None:
    if not 0 < num_classes <= MAX_CLASSES:
        raise ValueError(f"num_classes {num_classes} out of range 1..{MAX_CLASSES}")
    if len(set(classes)) != len(classes) or any(not 0 <= c < num_classes for c in classes):
        raise ValueError("classes must be distinct ids in [0, num_classes)")


def _cell(value: str, what: str, new: bool) -> None:
    if (new and value == cells.NEW) or cells.is_chunk(value):
        return
    raise ValueError(f"{what} must be a cell chunk <i>_<j>{' or new' if new else ''}, "
                     f"not {value!r}")


class Tick(Body):
    """Clock -> everyone: virtual time `t_s` (tick `t`) has come for the robots of `roster`;
    `cells[i]` is where `roster[i]` said, in its status of the last tick, it is at this one
    (its grid cell, protocol.cells), or `new` if it said nothing (it joins or comes back):
    whom a robot on spatial keys waits for (docs/fleet.md)."""

    t: Count
    t_s: float
    roster: list[str]  # robots taking part in this tick (alive and joined), sorted
    cells: list[str]  # one per roster entry: a cell chunk or `new`
    last: bool  # the final tick: every open encounter ends with it

    def __post_init__(self) -> None:
        if self.t < 0:
            raise ValueError("tick t must be >= 0")
        _finite(self, "t_s")
        if len(self.roster) > MAX_ROSTER or len(set(self.roster)) != len(self.roster):
            raise ValueError(f"roster must hold at most {MAX_ROSTER} distinct robot ids")
        for r in self.roster:
            check_id(r, "roster entry")
        if len(self.cells) != len(self.roster):
            raise ValueError("cells must give one cell (or new) per roster entry")
        for c in self.cells:
            _cell(c, "a tick's cell", new=True)


class PoseReport(Body):
    """Robot -> everyone: where it is at tick `t`, how it moves, which classes it knows
    (what a `classes.query` would answer, so an encounter needs no classes round trip) and
    how it knows each (`hops[i]` for `classes[i]`: 0 = from its own data, h = learnt from a
    robot that knew it through h - 1 hops; the provenance a student weighs, docs/fleet.md)."""

    t: Count
    x: float  # north, m
    y: float  # east, m
    heading: float  # rad, NED yaw (0 = north, pi/2 = east)
    vx: float  # velocity north, m/s
    vy: float  # velocity east, m/s
    classes: list[int]
    num_classes: int
    hops: list[Count]

    def __post_init__(self) -> None:
        if self.t < 0:
            raise ValueError("tick t must be >= 0")
        _finite(self, "x", "y", "heading", "vx", "vy")
        _classes(self.classes, self.num_classes)
        if len(self.hops) != len(self.classes) or any(h > MAX_HOPS for h in self.hops):
            raise ValueError(f"hops must give one count in 0..{MAX_HOPS} per class")


class ExchangeRecord(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One knowledge transfer a robot asked for (it is the student, `teacher` answered)."""

    teacher: str
    asked_t: int  # tick the request went out
    arrived_s: float  # virtual time the answer arrived over the link (-1: none)
    ended_t: int  # tick the exchange ended (learnt, or failed)
    outcome: str  # "learned", or what stopped it (window closed, lost, peer gone, error)
    strategy: str
    n_used: int  # pseudo-samples per class asked for (budget-aware)
    p_enc_used: str
    pseudo_samples: int  # received and distilled (0 unless learned)
    bytes: int  # every attempt's request and every answer that came back, both ways
    messages: int

    def __post_init__(self) -> None:
        check_id(self.teacher, "teacher")
        _finite(self, "arrived_s")
        if min(self.asked_t, self.ended_t, self.n_used, self.pseudo_samples, self.bytes,
               self.messages) < 0:
            raise ValueError("exchange counts and ticks must be >= 0")


class EncounterRecord(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A time in radio range of `peer`: from tick `start_t` up to (not including) `end_t`."""

    peer: str
    start_t: int
    end_t: int
    start_s: float
    end_s: float
    outcome: str  # "out of range", "peer left", "end of simulation"

    def __post_init__(self) -> None:
        check_id(self.peer, "peer")
        _finite(self, "start_s", "end_s")
        if not 0 <= self.start_t <= self.end_t:
            raise ValueError("encounter ticks must satisfy 0 <= start_t <= end_t")


class StatusReport(Body):
    """Robot -> everyone (the clock listens): done with tick `t`; its model's accuracy on the
    test session, what it knows, its bytes so far, what ended this tick, and the grid cell
    (protocol.cells) it will be in at tick t + 1 (`next_cell`): the clock lists it in tick
    t + 1, for the robots on spatial keys to know whom to wait for."""

    t: Count
    accuracy: float
    macro_accuracy: float
    classes: list[int]
    num_classes: int
    kt_bytes: Count  # cumulative bytes of the exchanges this robot asked for
    sent_bytes: Count  # cumulative bytes of everything this robot sent
    exchanges: list[ExchangeRecord]  # exchanges that ended this tick
    encounters: list[EncounterRecord]  # encounters that ended this tick
    next_cell: str  # a cell chunk <i>_<j>

    def __post_init__(self) -> None:
        _cell(self.next_cell, "next_cell", new=False)
        for name in ("accuracy", "macro_accuracy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a finite number in [0, 1]")
        _classes(self.classes, self.num_classes)
        if self.t < 0 or self.kt_bytes < 0 or self.sent_bytes < 0:
            raise ValueError("tick and byte counts must be >= 0")
        if len(self.exchanges) > MAX_RECORDS or len(self.encounters) > MAX_RECORDS:
            raise ValueError(f"at most {MAX_RECORDS} records per status")


register(TICK, Tick)
register(POSE, PoseReport)
register(STATUS, StatusReport)
