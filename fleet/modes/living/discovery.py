"""What discovery cost a living fleet (results.json `living.discovery`): the pose messages each
robot handled per tick, the robots it waited for, and its wall time split into learning,
waiting and bus work per virtual hour — read from the robots' ledgers (agents.peer)."""

from __future__ import annotations

import json
import statistics
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec

from recordings.files import MiB, read_capped


class WallSplit(msgspec.Struct, forbid_unknown_fields=True):
    learning: float  # answering as a teacher, distilling, planning a query
    waiting: float  # the robot's thread idle: for poses, the clock, answers
    bus: float  # handling ticks, poses and answers, moving its subscription


class Record(msgspec.Struct, forbid_unknown_fields=True):
    """One robot's `discovery` (PeerRobot.discovery_record)."""

    mode: str
    first_t: int
    last_t: int
    # The ticks first_t..last_t as a histogram: [pose messages handled of a tick, ticks]
    # (a robot keeps no per-tick list: its record is bounded however long it runs).
    poses: list[tuple[int, int]]
    stale: int  # poses of a tick it had closed already (counted in the total only)
    missed: int  # ticks between first_t and last_t it was cut off from (in no histogram)
    neighbours: tuple[int, int]  # the robots it waited for, summed over ticks; those ticks
    refused: int
    tick_s: float
    wall_s: WallSplit

    def __post_init__(self) -> None:
        flat = [v for pair in self.poses for v in pair]
        if self.mode not in ("spatial", "all") or self.last_t < self.first_t - 1 \
                or self.ticks != max(0, self.last_t - self.first_t + 1 - self.missed) \
                or min(flat + list(self.neighbours) + [self.refused, self.stale,
                                                       self.missed, 0]) < 0 \
                or len({n for n, _ in self.poses}) != len(self.poses) \
                or not self.tick_s > 0:
            raise ValueError("an inconsistent discovery record")

    @property
    def ticks(self) -> int:
        return sum(k for _, k in self.poses)


def read(robots_dir: Path) -> tuple[list[Record], list[str]]:
    """Every robot ledger's discovery record, and what could not be read (file: why)."""
    out, bad = [], []
    for path in sorted(robots_dir.glob("*.ledger.json")):
        try:
            extra = json.loads(read_capped(path, 16 * MiB, "ledger")).get("extra") or {}
            if "discovery" in extra:
                out.append(msgspec.convert(extra["discovery"], Record))
        except (OSError, ValueError, AttributeError, msgspec.ValidationError) as e:
            bad.append(f"{path.name}: {e}"[:300])
    return out, bad


def summarize(records: list[Record]) -> dict[str, Any]:
    """The fleet's figures: poses per robot per tick (median, mean, max, total), the mean
    neighbourhood, and each part of the wall time per virtual hour (mean and max robot)."""
    if not records:
        return {}
    hist: Counter[int] = Counter()
    for r in records:
        for n, k in r.poses:
            hist[n] += k
    ticks = sum(hist.values())
    near_sum, near_ticks = (sum(r.neighbours[i] for r in records) for i in (0, 1))
    hours = [max(1, r.ticks) * r.tick_s / 3600 for r in records]
    wall = {}
    for part in ("learning", "waiting", "bus"):
        v = [getattr(r.wall_s, part) / h for r, h in zip(records, hours, strict=True)]
        wall[part] = {"mean": round(statistics.fmean(v), 1), "max": round(max(v), 1)}
    total = sum(n * k for n, k in hist.items())
    return {
        "mode": sorted({r.mode for r in records}),
        "robots": len(records),
        "poses_per_robot_tick": {"median": _median(hist) if ticks else 0,
                                 "mean": round(total / ticks, 2) if ticks else 0,
                                 "max": max(hist, default=0)},
        "poses_total": total + sum(r.stale for r in records),
        "neighbourhood_mean": round(near_sum / near_ticks, 2) if near_ticks else 0,
        "refused_poses": sum(r.refused for r in records),
        "wall_per_virtual_hour_s": wall}


def _median(hist: Counter[int]) -> float:
    """statistics.median of the multiset `hist` (value -> how often), without expanding it."""
    n = sum(hist.values())
    lo_i, hi_i = (n - 1) // 2, n // 2  # the middle element(s), 0-based
    seen, lo = 0, None
    for v in sorted(hist):
        seen += hist[v]
        if lo is None and seen > lo_i:
            lo = v
        if seen > hi_i:
            return v if lo == v else (lo + v) / 2
    raise ValueError("an empty histogram")
