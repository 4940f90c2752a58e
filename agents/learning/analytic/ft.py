"""FT baseline: an MLP fine-tuned by SGD on each new session only (catastrophic forgetting)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .learner import check_classes, check_task, squeeze_heads
from .sgd import HeadMLPs, SGDConfig


class FineTune:
    name = "FT"

    def __init__(
        self, dim: int, classes: int | Sequence[int], *, seed: int, cfg: SGDConfig | None = None
    ) -> None:
        self.dim, self.classes = int(dim), check_classes(classes)
        self.net = HeadMLPs(self.dim, self.classes, cfg or SGDConfig(), seed)

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        X, y = check_task(X, labels, self.dim, self.classes)
        self.net.train(X, y)  # the new session only: nothing of earlier sessions is kept

    def predict(self, X: np.ndarray) -> np.ndarray:
        return squeeze_heads(self.net.predict(X), self.classes)
