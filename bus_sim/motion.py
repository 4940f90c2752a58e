"""Robots that move: a session's trajectory driven in virtual time, and radio range between two.

A robot drives the frames of its own NCLT session (the world's trajectory on the real
2012-01-08 track), starting `offset_s` into it and looping when it ends (the jump from the
last frame back to the first is a teleport, as the world's 10 s transits between road
segments are). At virtual time t its pose is the last frame at or before session time
(offset + t) mod duration — no interpolation, so a test can recompute every pose exactly from
the world. Two robots are in range when their distance is at most `range_m`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GAP_FACTOR = 1.5  # a step longer than this many frame periods is a gap: no velocity across it


@dataclass(frozen=True)
class Pose:
    """Where a robot is (m, NCLT local frame: x north, y east) and how it moves (m/s)."""

    x: float
    y: float
    heading: float  # rad, NED yaw
    vx: float
    vy: float


class Track:
    """One robot's drive through its session in virtual time."""

    def __init__(self, t: np.ndarray, x: np.ndarray, y: np.ndarray, heading: np.ndarray,
                 offset_s: float = 0.0) -> None:
        t = np.asarray(t, np.float64)
        if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
            raise ValueError("a track needs at least two frames in increasing time order")
        self.t_rel = t - t[0]
        self.period = float(np.median(np.diff(self.t_rel)))
        self.duration = float(self.t_rel[-1] + self.period)  # then it starts over
        self.x, self.y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        self.heading = np.asarray(heading, np.float64)
        if not math.isfinite(offset_s) or offset_s < 0:
            raise ValueError(f"offset_s must be a finite number >= 0, got {offset_s!r}")
        self.offset_s = float(offset_s)

    @classmethod
    def of_session(cls, session: object, offset_s: float = 0.0) -> Track:
        """The track of a bus_sim.world Session (its t, x, y, heading arrays)."""
        return cls(session.t, session.x, session.y, session.heading, offset_s)  # type: ignore[attr-defined]

    def frame(self, t_s: float) -> int:
        """Index of the frame the robot is at, virtual time t_s."""
        u = (self.offset_s + float(t_s)) % self.duration
        return int(np.searchsorted(self.t_rel, u, side="right")) - 1

    def pose(self, t_s: float) -> Pose:
        k = self.frame(t_s)
        vx = vy = 0.0
        if k + 1 < len(self.t_rel):
            dt = self.t_rel[k + 1] - self.t_rel[k]
            if dt <= GAP_FACTOR * self.period:  # a real step, not a gap or a transit
                vx = float((self.x[k + 1] - self.x[k]) / dt)
                vy = float((self.y[k + 1] - self.y[k]) / dt)
        return Pose(float(self.x[k]), float(self.y[k]), float(self.heading[k]), vx, vy)


def distance(a: Pose, b: Pose) -> float:
    return math.hypot(a.x - b.x, a.y - b.y)


def in_range(a: Pose, b: Pose, range_m: float) -> bool:
    return distance(a, b) <= range_m


def predicted_window(a: Pose, b: Pose, range_m: float, cap_s: float) -> float:
    """How long two robots in range stay in range if both keep their velocity (at most cap_s):
    the positive root of |p + v tau| = range_m, p and v relative position and velocity."""
    px, py = b.x - a.x, b.y - a.y
    vx, vy = b.vx - a.vx, b.vy - a.vy
    c = px * px + py * py - range_m * range_m
    if c > 0:
        return 0.0  # already out of range
    vv = vx * vx + vy * vy
    if vv < 1e-12:
        return cap_s
    pv = px * vx + py * vy
    tau = (-pv + math.sqrt(pv * pv - vv * c)) / vv
    return min(cap_s, max(0.0, tau))


def offset_s(duration_s: float, replica: int, replicas: int) -> float:
    """Where the `replica`-th of `replicas` robots sharing one session starts: evenly spread
    over it (q/m of its duration); a robot alone on its session starts at its beginning,
    where NCLT starts."""
    if not 0 <= replica < replicas:
        raise ValueError(f"replica {replica} out of range 0..{replicas - 1}")
    return replica * duration_s / replicas
