"""What discovery cost a living fleet (results.json `living.discovery`): the pose messages each
robot handled per tick, the robots it waited for, and its wall time split into learning,
waiting and bus work per virtual hour — read from the robots' ledgers (agents.peer)."""

from __future__ import annotations

import json
import statistics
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
    poses: list[int]  # per tick first_t..last_t: pose messages handled of that tick
    neighbours: list[int]  # per tick: the robots it waited for
    refused: int
    late: int
    tick_s: float
    wall_s: WallSplit

    def __post_init__(self) -> None:
        if self.mode not in ("spatial", "all") or self.last_t < self.first_t - 1 \
                or len(self.poses) != max(0, self.last_t - self.first_t + 1) \
                or min(self.poses + self.neighbours + [self.refused, self.late, 0]) < 0 \
                or not self.tick_s > 0:
            raise ValueError("an inconsistent discovery record")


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
    poses = [p for r in records for p in r.poses]
    near = [n for r in records for n in r.neighbours]
    hours = [max(1, len(r.poses)) * r.tick_s / 3600 for r in records]
    wall = {}
    for part in ("learning", "waiting", "bus"):
        v = [getattr(r.wall_s, part) / h for r, h in zip(records, hours, strict=True)]
        wall[part] = {"mean": round(statistics.fmean(v), 1), "max": round(max(v), 1)}
    return {
        "mode": sorted({r.mode for r in records}),
        "robots": len(records),
        "poses_per_robot_tick": {"median": statistics.median(poses) if poses else 0,
                                 "mean": round(statistics.fmean(poses), 2) if poses else 0,
                                 "max": max(poses, default=0)},
        "poses_total": sum(poses),
        "neighbourhood_mean": round(statistics.fmean(near), 2) if near else 0,
        "refused_poses": sum(r.refused for r in records),
        "late_poses": sum(r.late for r in records),
        "wall_per_virtual_hour_s": wall}
