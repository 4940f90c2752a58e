"""Hold samples back until their class is backed by k of them (the privacy of App. A's Q).

With one-hot targets, column c of Q = sum x y^T is the sum of the features of class c's
samples: in an update where class c has a single sample, that column *is* the sample, a
feature row leaving the robot inside "sufficient statistics" (measured: 20 of the 25
200-frame sessions of `paper_dsi` have such a class). A robot that promises that no feature
row leaves it (`allow_raw = false`) therefore releases a sample into its next update only
once its class (the argmax of its target row) has at least `k` samples among those pending;
the others wait for later sessions. The rule is a pure function of the sequence of
observations, so the fleet's centralised reference replays it exactly (fleet_data.py), and
W is checked against the centralised W of the *released* samples.
"""

from __future__ import annotations

import numpy as np


class HoldBack:
    """Rows waiting for their class to reach `k` pending samples (k = 1: nothing waits)."""

    def __init__(self, k: int, classes: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"k must be an int >= 1, got {k!r}")
        self.k, self.classes = k, int(classes)
        self._X: np.ndarray | None = None
        self._Y: np.ndarray | None = None

    @property
    def held(self) -> int:
        return 0 if self._X is None else int(self._X.shape[0])

    def step(self, X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add admitted rows X [n, D] with targets Y ([n] labels or [n, C] rows); return the
        rows released now (held ones first, then new ones, in their order)."""
        if self.k == 1:
            return X, Y
        if self._X is not None:
            X = np.concatenate([self._X, X.astype(self._X.dtype, copy=False)])
            Y = np.concatenate([self._Y, Y.astype(self._Y.dtype, copy=False)])
        cls = Y if Y.ndim == 1 else np.argmax(Y, axis=1)
        counts = np.bincount(cls, minlength=self.classes)
        go = counts[cls] >= self.k
        self._X, self._Y = (X[~go], Y[~go]) if not go.all() else (None, None)
        return X[go], Y[go]
