"""Train/test splits of a session by contiguous frame blocks (no torch: robots import it)."""

from __future__ import annotations

import numpy as np

SESSION_CUT_TAG = 0xD51  # the cut of session i is seeded by [seed, i, SESSION_CUT_TAG]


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


def cut_session(n: int, index: int, *, seed: int, train_per_session: int,
                test_per_session: int, test_frac: float = 0.25,
                block: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The frames of session `index` (of `n`) a DSI run trains and tests on: blocks of `block`
    frames, `test_frac` of them test blocks, then up to `train_per_session` / `test_per_session`
    frames drawn from each side (sorted). Seeded by (seed, index) only, so the DSI engine,
    every DSI node and the centralised reference cut a session identically."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, SESSION_CUT_TAG]))
    tr, te = split_session(n, test_frac=test_frac, block=block, rng=rng)
    tr = np.sort(rng.choice(tr, min(train_per_session, tr.size), replace=False))
    te = np.sort(rng.choice(te, min(test_per_session, te.size), replace=False))
    return tr, te
