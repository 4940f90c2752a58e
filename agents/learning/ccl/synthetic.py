"""Synthetic CPM-like sessions for tests and benchmarks (NOT the project's world model).

Places are cells of a square grid; a sample of class c is the softmax of a generic
classifier's logits: a bump around c (neighbouring cells get partial credit) plus Gaussian
noise, plus a per-session random bias (appearance change between sessions).
"""

from __future__ import annotations

import math

import numpy as np


def _logits(rng: np.random.Generator, y: np.ndarray, side: int, bias: np.ndarray,
            sharp: float, noise: float) -> np.ndarray:
    C = side * side
    gy, gx = np.divmod(np.arange(C), side)
    d2 = (gy[y][:, None] - gy[None, :]) ** 2 + (gx[y][:, None] - gx[None, :]) ** 2
    return sharp * np.exp(-d2 / 2.0) + bias[None, :] + noise * rng.standard_normal((y.size, C))


def synthetic_sessions(
    num_classes: int = 100, sessions: int = 25, per_class: int = 30, *, seed: int,
    sharp: float = 3.0, noise: float = 1.0, session_bias: float = 0.5,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], tuple[np.ndarray, np.ndarray]]:
    """(training sessions [(X float32 [n, C], y int64 [n])...], test session (X, y))."""
    side = math.isqrt(num_classes)
    if side * side != num_classes:
        raise ValueError("num_classes must be a perfect square (grid of places)")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(sessions + 1):
        y = np.repeat(np.arange(num_classes), per_class)
        bias = session_bias * rng.standard_normal(num_classes)
        z = _logits(rng, y, side, bias, sharp, noise)
        z -= z.max(axis=1, keepdims=True)
        X = np.exp(z)
        X /= X.sum(axis=1, keepdims=True)
        out.append((X.astype(np.float32), y.astype(np.int64)))
    return out[:sessions], out[sessions]
