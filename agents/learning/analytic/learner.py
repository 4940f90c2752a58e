"""The one small interface every continual learner implements, and label-head helpers.

A learner serves H label heads at once (e.g. the five S2 Patterns, or the M cplanet
partitions): labels are int64 [n, H], head h having ``classes[h]`` classes. Analytic learners
share one R across heads (only Q differs); SGD learners keep one network per head.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .statistics import Statistics


@runtime_checkable
class Learner(Protocol):
    """Continual learner: sees tasks in order, never re-reads an earlier task's data."""

    name: str

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        """Learn one task: X float [n, dim], labels int [n, H] (or [n] when H = 1)."""
        ...

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Predicted class ids int64 [n, H] (or [n] when H = 1)."""
        ...


def check_classes(classes: int | Sequence[int]) -> tuple[int, ...]:
    """Normalise the per-head class counts to a tuple of positive ints."""
    cl = (classes,) if isinstance(classes, int | np.integer) else tuple(classes)
    if not cl or any(
        isinstance(c, bool) or not isinstance(c, int | np.integer) or c < 1 for c in cl
    ):
        raise ValueError(f"classes must be positive ints (one per head), got {classes!r}")
    return tuple(int(c) for c in cl)


def check_task(
    X: Any, labels: Any, dim: int, classes: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Validate a task; returns (X float, labels int64 [n, H])."""
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[1] != dim or X.dtype.kind != "f":
        raise ValueError(f"X must be a float array [n, {dim}], got {X.dtype} {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X contains NaN or Inf")
    y = np.asarray(labels)
    if y.ndim == 1:
        y = y[:, None]
    if y.dtype.kind not in "iu" or y.shape != (X.shape[0], len(classes)):
        raise ValueError(
            f"labels must be int [n={X.shape[0]}, H={len(classes)}], got {y.dtype} {y.shape}"
        )
    hi = np.asarray(classes)
    if y.size and (np.any(y < 0) or np.any(y >= hi[None, :])):
        raise ValueError(f"labels outside [0, classes) for classes={classes}")
    return X, y.astype(np.int64)


def heads_one_hot(labels: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    """Concatenated one-hot targets [n, sum(classes)] for labels int [n, H]."""
    offsets = np.concatenate([[0], np.cumsum(classes)[:-1]])
    Y = np.zeros((labels.shape[0], int(sum(classes))))
    rows = np.arange(labels.shape[0])
    for h, off in enumerate(offsets):
        Y[rows, off + labels[:, h]] = 1.0
    return Y


def heads_argmax(scores: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    """Per-head argmax of concatenated scores [n, sum(classes)] -> int64 [n, H]."""
    bounds = np.concatenate([[0], np.cumsum(classes)])
    return np.stack(
        [np.argmax(scores[:, a:b], axis=1) for a, b in zip(bounds[:-1], bounds[1:], strict=True)],
        axis=1,
    ).astype(np.int64)


def squeeze_heads(pred: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    return pred[:, 0] if len(classes) == 1 else pred


class StatisticsLearner(ABC):
    """An analytic learner whose state is one additive Statistics over all its heads: a task
    adds to it, and the weights are solved when first needed after that (ACIL's closed form,
    cplanet's heads, ACIL-REG). A subclass sets `dim`, `classes`, `stats` and `_W`."""

    dim: int
    classes: tuple[int, ...]
    stats: Statistics
    _W: np.ndarray | None

    def features(self, X: np.ndarray) -> np.ndarray:
        """What the statistics sum over: the descriptors themselves, by default."""
        return X

    @abstractmethod
    def solve(self) -> np.ndarray:
        """Weights [features, sum(classes)] from the statistics."""

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        X, y = check_task(X, labels, self.dim, self.classes)
        self.stats.update(self.features(X), heads_one_hot(y, self.classes))
        self._W = None

    @property
    def W(self) -> np.ndarray:
        """Weights [features, sum(classes)], solved once per change of the statistics."""
        if self._W is None:
            self._W = self.solve()
        return self._W
