"""Replay baseline: a bounded buffer of past samples (reservoir sampling) mixed into SGD."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .learner import check_classes, check_task, squeeze_heads
from .sgd import HeadMLPs, SGDConfig


class Replay:
    """Each task trains on (task + buffer); then the buffer absorbs the task by reservoir
    sampling (Vitter's algorithm R), so it holds a uniform sample of everything seen."""

    name = "Replay"

    def __init__(
        self,
        dim: int,
        classes: int | Sequence[int],
        *,
        seed: int,
        buffer_size: int = 500,
        cfg: SGDConfig | None = None,
    ) -> None:
        if buffer_size < 1:
            raise ValueError(f"buffer_size must be >= 1, got {buffer_size}")
        self.dim, self.classes, self.buffer_size = int(dim), check_classes(classes), buffer_size
        self.net = HeadMLPs(self.dim, self.classes, cfg or SGDConfig(), seed)
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EB]))
        self.bx = np.zeros((0, self.dim), np.float32)
        self.by = np.zeros((0, len(self.classes)), np.int64)
        self.seen = 0

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        X, y = check_task(X, labels, self.dim, self.classes)
        self.net.train(np.concatenate([X, self.bx]), np.concatenate([y, self.by]))
        for i in range(X.shape[0]):  # reservoir update
            if self.bx.shape[0] < self.buffer_size:
                self.bx = np.concatenate([self.bx, X[i : i + 1].astype(np.float32)])
                self.by = np.concatenate([self.by, y[i : i + 1]])
            else:
                j = int(self.rng.integers(0, self.seen + 1))
                if j < self.buffer_size:
                    self.bx[j] = X[i]
                    self.by[j] = y[i]
            self.seen += 1

    def predict(self, X: np.ndarray) -> np.ndarray:
        return squeeze_heads(self.net.predict(X), self.classes)
