"""Accuracy metrics shared by the CCL and DSI learners (numpy only)."""

from __future__ import annotations

import numpy as np


def macro_accuracy(pred: np.ndarray, y: np.ndarray) -> float:
    """Mean over the classes present in `y` of the per-class recall (class-averaged top-1)."""
    pred, y = np.asarray(pred), np.asarray(y)
    return float(np.mean([np.mean(pred[y == c] == c) for c in np.unique(y)]))
