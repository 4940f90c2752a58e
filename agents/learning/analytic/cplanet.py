"""cplanet-style combinatorial classes (App. A): M shifted partitions as heads sharing one R.

A place is the tuple (s_1, ..., s_M) of its cells in M shifted grids. One Statistics with the
heads' one-hot targets concatenated holds R once and Q = [Q_1 | ... | Q_M]; a single Cholesky
factor solves every head. A fine class k (a tuple, row k of ``codebook``) scores the sum of
its cells' head scores, as cplanet combines the partitions' predictions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .learner import StatisticsLearner, check_classes
from .statistics import Statistics


def codebook_from_labels(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(codebook [K, M] of distinct tuples, fine class id [n] of each row of labels [n, M])."""
    codebook, inverse = np.unique(np.asarray(labels), axis=0, return_inverse=True)
    return codebook.astype(np.int64), inverse.reshape(-1).astype(np.int64)


class CPlanetHeads(StatisticsLearner):
    """Analytic multi-head classifier over M partitions; lam added once at solve time."""

    name = "ACIL-cplanet"

    def __init__(self, dim: int, classes: int | Sequence[int], *, lam: float = 1.0) -> None:
        self.dim, self.classes, self.lam = int(dim), check_classes(classes), float(lam)
        self.stats = Statistics(self.dim, int(sum(self.classes)), keep_raw=False)
        self.offsets = np.concatenate([[0], np.cumsum(self.classes)[:-1]]).astype(np.int64)
        self._W: np.ndarray | None = None

    def solve(self) -> np.ndarray:
        return self.stats.solve(self.lam)

    def head_scores(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=np.float64) @ self.W

    def predict_fine(self, X: np.ndarray, codebook: np.ndarray) -> np.ndarray:
        """Fine class (row of codebook [K, M]) maximising the summed head scores."""
        cb = np.asarray(codebook, dtype=np.int64)
        if cb.ndim != 2 or cb.shape[1] != len(self.classes):
            raise ValueError(f"codebook must be [K, {len(self.classes)}], got {cb.shape}")
        S = self.head_scores(X)
        fine = np.zeros((S.shape[0], cb.shape[0]))
        for m in range(cb.shape[1]):
            fine += S[:, self.offsets[m] + cb[:, m]]
        return np.argmax(fine, axis=1).astype(np.int64)
