"""Targets for the statistics: one-hot ground truth, teacher soft labels and the entropy filter."""

from __future__ import annotations

from typing import Any

import numpy as np

from .statistics import Statistics


def one_hot(labels: Any, classes: int) -> np.ndarray:
    """int labels [n] -> float64 one-hot [n, classes]; labels must lie in [0, classes)."""
    y = np.asarray(labels)
    if y.ndim != 1 or y.dtype.kind not in "iu":
        raise ValueError(f"labels must be a 1-D integer array, got {y.dtype} shape {y.shape}")
    if y.size and (y.min() < 0 or y.max() >= classes):
        raise ValueError(f"labels must lie in [0, {classes}), got range [{y.min()}, {y.max()}]")
    out = np.zeros((y.shape[0], classes))
    out[np.arange(y.shape[0]), y] = 1.0
    return out


def softmax(logits: Any, temperature: float = 1.0) -> np.ndarray:
    """Row-wise softmax of teacher logits [n, C] (stable, float64)."""
    z = np.asarray(logits, dtype=np.float64)
    if z.ndim != 2 or not np.all(np.isfinite(z)):
        raise ValueError("logits must be a finite 2-D array [n, C]")
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    z = z / temperature
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def _check_probs(P: Any) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 2 or not np.all(np.isfinite(P)):
        raise ValueError("teacher probabilities must be a finite 2-D array [n, C]")
    if np.any(P < 0) or (P.size and np.max(np.abs(P.sum(axis=1) - 1.0)) > 1e-6):
        raise ValueError("teacher probabilities must be >= 0 with rows summing to 1 (1e-6)")
    return P


def entropy(P: Any) -> np.ndarray:
    """Shannon entropy H(y) = -sum_i p_i log p_i per row, natural log, 0 log 0 = 0 (App. A)."""
    P = _check_probs(P)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(P > 0, P * np.log(P), 0.0)
    return -terms.sum(axis=1)


def entropy_filter(P: Any, tau: float) -> np.ndarray:
    """Mask of admitted samples, D_filtered = {(x, y) | H(y) < tau} (Appendix A)."""
    if not np.isfinite(tau):
        raise ValueError(f"tau must be finite, got {tau}")
    return entropy(P) < tau


def teacher_statistics(
    X: Any, P: Any, tau: float, *, keep_raw: bool = True
) -> tuple[Statistics, np.ndarray]:
    """Statistics of the entropy-filtered teacher soft labels; returns (stats, admitted mask)."""
    X = np.asarray(X)
    P = _check_probs(P)
    if X.ndim != 2 or X.shape[0] != P.shape[0]:
        raise ValueError(f"X {X.shape} and teacher probabilities {P.shape} must have equal rows")
    mask = entropy_filter(P, tau)
    stats = Statistics(X.shape[1], P.shape[1], keep_raw=keep_raw)
    stats.update(X[mask], P[mask])
    return stats, mask


def label_statistics(X: Any, labels: Any, classes: int, *, keep_raw: bool = True) -> Statistics:
    """Statistics of ground-truth labels (the one-hot variant)."""
    X = np.asarray(X)
    stats = Statistics(X.shape[1] if X.ndim == 2 else -1, classes, keep_raw=keep_raw)
    stats.update(X, one_hot(labels, classes))
    return stats
