"""FT baseline: an MLP fine-tuned by SGD on each new session only (catastrophic forgetting)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .learner import check_classes, check_task, squeeze_heads
from .sgd import FitRecord, HeadMLPs, SGDConfig


class FineTune:
    """One MLP per head, trained on each task's data alone. With ``cfg = sgd.CONVERGED`` every
    task is fit to convergence (stopping rule in `SGDConfig`), so what FT loses on earlier
    tasks is forgetting, not under-fitting; `records` says how each task's training ended."""

    name = "FT"

    def __init__(
        self, dim: int, classes: int | Sequence[int], *, seed: int, cfg: SGDConfig | None = None
    ) -> None:
        self.dim, self.classes = int(dim), check_classes(classes)
        self.net = HeadMLPs(self.dim, self.classes, cfg or SGDConfig(), seed)

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        X, y = check_task(X, labels, self.dim, self.classes)
        self.net.train(X, y)  # the new session only: nothing of earlier sessions is kept

    @property
    def records(self) -> list[FitRecord]:
        """One FitRecord per task seen: passes, final training loss, converged, per head."""
        return self.net.records

    def predict(self, X: np.ndarray) -> np.ndarray:
        return squeeze_heads(self.net.predict(X), self.classes)
