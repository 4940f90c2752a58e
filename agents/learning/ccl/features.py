"""Query features of the MIA strategies: uniform simplex samples, reciprocal-rank k-hot, entropy."""

from __future__ import annotations

import numpy as np

from protocol.pseudo import khot_to_dense

__all__ = ["uniform_simplex", "rr_khot", "random_khot", "entropy", "khot_to_dense", "to_rrf"]


def uniform_simplex(rng: np.random.Generator, m: int, num_classes: int) -> np.ndarray:
    """US queries: x_i = u_i / ||u_i||_1 with u_i ~ U[0, 1)^|C| (paper eq. of the US strategy)."""
    u = rng.random((m, num_classes), dtype=np.float64) + 1e-12
    return (u / u.sum(axis=1, keepdims=True)).astype(np.float32)


def rr_khot(scores: np.ndarray, k: int) -> np.ndarray:
    """Sparse k-hot f^RR: indices of the k largest scores in rank order [n, k] (paper eq. f^RR).

    Rank r (1-based) carries value 1/r, the remaining |C| - k entries 0 (Sec. V-A (7)).
    Ties are broken by the lower class index (stable sort), so the map is deterministic.
    """
    scores = np.asarray(scores)
    if scores.ndim != 2 or not 1 <= k <= scores.shape[1]:
        raise ValueError(f"need scores [n, C] with 1 <= k <= C, got {scores.shape}, k={k}")
    return np.argsort(-scores, axis=1, kind="stable")[:, :k].astype(np.int64)


def random_khot(rng: np.random.Generator, m: int, num_classes: int, k: int) -> np.ndarray:
    """RR queries: f^RR(u / ||u||_1) of uniform u; the L1 norm does not change the ranking."""
    return rr_khot(rng.random((m, num_classes)), k)


def entropy(P: np.ndarray) -> np.ndarray:
    """H(x) = -sum_c P(c|x) log P(c|x) per row (paper eq. of the Entropy strategy)."""
    P = np.asarray(P, dtype=np.float64)
    return -(P * np.log(np.clip(P, 1e-30, None))).sum(axis=1)


def to_rrf(X: np.ndarray, k: int) -> np.ndarray:
    """Map embedding CPMs [n, C] to their dense k-hot RR feature (the model's input space)."""
    return khot_to_dense(rr_khot(X, k), X.shape[1])
