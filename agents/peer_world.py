"""The read-only world a living-fleet robot reads: one per process, built before any bus exists.

Every robot of a living fleet needs the same world (its session's frames, the test session,
the embedding model). `shared_world` memoises it per (config, seed) in the process, and
`prebuild` fills it for a list of sessions: a zygote (fleet/deploy/zygote.py) calls `prebuild` once
and forks the robots, which then find everything built and share its memory pages
copy-on-write. A robot started as a fresh interpreter builds only what it reads.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterable
from typing import Any

import numpy as np

from bus_sim.world import World, WorldConfig

_worlds: dict[tuple[str, int], World] = {}
_features: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}
_lock = threading.Lock()


def shared_world(world: dict[str, Any], seed: int) -> World:
    """The process's World for this [world] table and seed (built on first use)."""
    key = (json.dumps(world, sort_keys=True), int(seed))
    with _lock:
        if key not in _worlds:
            _worlds[key] = World(WorldConfig.model_validate(world), seed=int(seed))
        return _worlds[key]


def features(w: World, date: str) -> tuple[np.ndarray, np.ndarray]:
    """(embedding CPMs, labels) of one session, memoised (read-only arrays)."""
    key = (id(w), date)
    with _lock:
        if key not in _features:
            X, y = w.features(date)
            X.flags.writeable = False
            y.flags.writeable = False
            _features[key] = (X, y)
        return _features[key]


def prebuild(world: dict[str, Any], seed: int, dates: Iterable[str]) -> World:
    """Build the world and the features of `dates` and of the test session now."""
    w = shared_world(world, seed)
    for d in dict.fromkeys([*dates, w.test_date]):
        features(w, d)
    return w
