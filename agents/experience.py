"""What one robot experienced: K random place classes of its own session (paper Sec. V-A (1))."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bus_sim.world import World


def derive_seed(*parts: int) -> int:
    """A seed that depends only on its parts, so any subset of a sweep draws the same numbers."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1, np.uint64)[0]
               >> np.uint64(1))


@dataclass(frozen=True)
class Experience:
    X: np.ndarray  # float32 [n, C] embedding CPMs of the frames seen
    y: np.ndarray  # int64 [n] place class of each frame
    classes: np.ndarray  # int64 [K] the classes experienced (sorted)
    num_classes: int


def experience(world: World, date: str, k: int, *, seed: int, scenario: int,
               index: int) -> Experience:
    """Frames of the K classes model `index` of scenario `scenario` experienced on `date`.

    The K classes are drawn among the classes the session actually visits, from a seed that
    depends only on (seed, scenario, index), never on the order robots are built in.
    """
    X, y = world.features(date)
    present = np.unique(y)
    if present.size == 0:
        raise ValueError(f"session {date} has no frames")
    rng = np.random.default_rng(derive_seed(seed, scenario, index, 0xC1A55))
    chosen = np.sort(rng.choice(present, size=min(k, present.size), replace=False))
    keep = np.isin(y, chosen)
    return Experience(X[keep], y[keep].astype(np.int64), chosen.astype(np.int64),
                      world.num_classes)
