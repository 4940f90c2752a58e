"""ACIL-REG (our definition): fixed random ReLU buffer layer + lambda chosen by GCV per head.

The paper names ACIL-REG ("adaptive regularization and feature enhancement") without defining
it. Ours, documented in docs/dsi.md:
* feature enhancement -- ACIL's buffer layer: phi(x) = ReLU(x B), B ~ N(0, 1/dim) of shape
  [dim, expansion], drawn from a seed shared by the whole fleet, so statistics of phi still add;
* adaptive regularisation -- for each head, lambda minimising generalised cross-validation
  GCV(lambda) = (RSS / (n C)) / (1 - df / n)^2 over a grid relative to trace(R) / E, with
  RSS and df from one eigendecomposition R = V diag(s) V^T and the sufficient statistics only:
      RSS = sum_c yy_c - sum_i ||b_i||^2 (s_i + 2 lambda) / (s_i + lambda)^2,  b = V^T Q,
      df  = sum_i s_i / (s_i + lambda).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from bus_sim.world.threads import single_thread

from .learner import StatisticsLearner, check_classes, heads_argmax, squeeze_heads
from .statistics import Statistics

DEFAULT_REL_GRID = np.logspace(-6, 1, 29)  # lambda / (trace(R) / E)


class RandomBuffer:
    """phi(x) = ReLU(x B); B from a fleet-shared seed (identical on every robot)."""

    def __init__(self, dim: int, expansion: int, seed: int) -> None:
        if expansion < 1:
            raise ValueError(f"expansion must be >= 1, got {expansion}")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB0FF]))
        self.B = (rng.standard_normal((dim, expansion)) / np.sqrt(dim)).astype(np.float32)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        # One BLAS thread: a float32 product's rounding depends on how many threads split it
        # (4 % of the features differ by an ulp between 1 and 2 threads, measured), and every
        # DSI node, the fleet's reference and the in-process learner must map x alike.
        with single_thread():
            return np.maximum(np.asarray(X, dtype=np.float32) @ self.B, 0.0)


def gcv_solve(
    stats: Statistics, classes: tuple[int, ...], rel_grid: np.ndarray = DEFAULT_REL_GRID
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(W [E, sum C], chosen lambda per head [H], GCV table [H, grid]) from statistics only."""
    n = stats.count
    if n < 2:
        raise ValueError(f"GCV needs at least 2 samples, got {n}")
    s, V = np.linalg.eigh(stats.R)
    s = np.clip(s, 0.0, None)  # rounding can make null eigenvalues slightly negative
    B = V.T @ stats.Q
    yy = stats.yy
    lambdas = np.asarray(rel_grid) * max(float(s.sum()) / s.shape[0], 1e-300)
    bounds = np.concatenate([[0], np.cumsum(classes)])
    W = np.empty_like(B)
    chosen = np.empty(len(classes))
    table = np.empty((len(classes), lambdas.shape[0]))
    for h, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        b2 = np.sum(B[:, a:b] ** 2, axis=1)
        for j, lam in enumerate(lambdas):
            den = s + lam
            rss = max(float(yy[a:b].sum() - np.sum(b2 * (s + 2 * lam) / den**2)), 0.0)
            df = float(np.sum(s / den))
            table[h, j] = rss / (n * (b - a)) / (1 - df / n) ** 2 if df < n - 1e-9 else np.inf
        chosen[h] = lambdas[int(np.argmin(table[h]))]
        W[:, a:b] = V @ (B[:, a:b] / (s + chosen[h])[:, None])
    return W, chosen, table


class ACILReg(StatisticsLearner):
    """ACIL with a fixed random buffer layer and per-head GCV-chosen regularisation."""

    name = "ACIL-REG"

    def __init__(
        self,
        dim: int,
        classes: int | Sequence[int],
        *,
        seed: int,
        expansion: int | None = None,
        rel_grid: np.ndarray = DEFAULT_REL_GRID,
    ) -> None:
        self.dim, self.classes = int(dim), check_classes(classes)
        self.buffer = RandomBuffer(self.dim, expansion or self.dim, seed)
        self.rel_grid = np.asarray(rel_grid, dtype=np.float64)
        self.stats = Statistics(self.buffer.B.shape[1], int(sum(self.classes)), keep_raw=False)
        self._W: np.ndarray | None = None
        self.lambdas: np.ndarray | None = None

    def features(self, X: np.ndarray) -> np.ndarray:
        return self.buffer(X)

    def solve(self) -> np.ndarray:
        W, self.lambdas, _ = gcv_solve(self.stats, self.classes, self.rel_grid)
        return W

    @property
    def expansion(self) -> int:
        """E, the buffer layer's width (E > dim is a real expansion)."""
        return int(self.buffer.B.shape[1])

    def lambda_report(self) -> list[dict[str, float | int | bool]]:
        """Per head, the lambda GCV chose for the current statistics: its value, its value
        relative to trace(R) / E (the grid's unit), its grid index, and whether it sits on
        the grid's edge (then the grid, not GCV, decided it)."""
        _ = self.W  # solve (and choose lambda) if the statistics changed
        assert self.lambdas is not None
        unit = max(float(np.trace(self.stats.R)) / self.expansion, 1e-300)
        out = []
        for lam in self.lambdas:
            j = int(np.argmin(np.abs(self.rel_grid * unit - lam)))
            out.append({"lambda": float(lam), "relative": float(lam / unit), "grid_index": j,
                        "at_edge": j in (0, len(self.rel_grid) - 1)})
        return out

    def predict(self, X: np.ndarray) -> np.ndarray:
        scores = self.buffer(X).astype(np.float64) @ self.W
        return squeeze_heads(heads_argmax(scores, self.classes), self.classes)
