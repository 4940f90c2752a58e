"""Train/test splits of a session by contiguous frame blocks (no torch: robots import it)."""

from __future__ import annotations

import numpy as np


def split_session(n: int, *, test_frac: float, block: int, rng: np.random.Generator):
    """Train/test frame indices from contiguous blocks of ``block`` frames (no neighbour
    frames shared between train and test, unlike a per-frame random split)."""
    starts = np.arange(0, n, block)
    order = rng.permutation(len(starts))
    n_test = max(1, int(round(test_frac * len(starts))))
    is_test = np.zeros(n, bool)
    for b in order[:n_test]:
        is_test[starts[b] : starts[b] + block] = True
    return np.flatnonzero(~is_test), np.flatnonzero(is_test)
