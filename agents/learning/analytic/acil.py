"""ACIL (Zhuang et al., NeurIPS 2022): analytic class-incremental learning, recursive least squares.

Two forms of the same classifier W = (sum X^T X + gamma I)^-1 sum X^T Y:
* ``form="recursive"`` -- ACIL's Woodbury recursion on the regularised inverse
  autocorrelation Phi = (R + gamma I)^-1 (ACIL eqs. (10) and (9)):
      Phi_k = Phi_{k-1} - Phi_{k-1} X_k^T (I + X_k Phi_{k-1} X_k^T)^-1 X_k Phi_{k-1},
      W_k   = W_{k-1} + Phi_k X_k^T (Y_k - X_k W_{k-1});
* ``form="closed"``    -- additive Statistics and one Cholesky solve (Appendix A, W = R^-1 Q);
  this is what a DSI fleet computes, and what the experiment uses at D = 4,096.
The classes of all heads share one R; ACIL's buffer layer is not used here (see ACIL-REG).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla

from .learner import (
    StatisticsLearner,
    check_classes,
    check_task,
    heads_argmax,
    heads_one_hot,
    squeeze_heads,
)
from .statistics import Statistics

DEFAULT_GAMMA = 1.0  # fixed a priori (not tuned): a unit ridge on L2-normalised descriptors


class ACIL(StatisticsLearner):
    """Analytic class-incremental learner with a fixed regulariser gamma."""

    name = "ACIL"

    def __init__(
        self,
        dim: int,
        classes: int | Sequence[int],
        *,
        gamma: float = DEFAULT_GAMMA,
        form: str = "closed",
    ) -> None:
        if form not in ("closed", "recursive"):
            raise ValueError(f"form must be 'closed' or 'recursive', got {form!r}")
        if not np.isfinite(gamma) or gamma <= 0:
            raise ValueError(f"gamma must be finite and > 0, got {gamma}")
        self.dim, self.classes, self.gamma, self.form = (
            int(dim),
            check_classes(classes),
            gamma,
            form,
        )
        total = int(sum(self.classes))
        if form == "closed":
            self.stats = Statistics(self.dim, total, keep_raw=False)
            self._W: np.ndarray | None = None
        else:
            self.Phi = np.eye(self.dim) / gamma  # (0 + gamma I)^-1 before any data
            self._W = np.zeros((self.dim, total))

    def fit_task(self, X: np.ndarray, labels: np.ndarray) -> None:
        if self.form == "closed":
            super().fit_task(X, labels)
            return
        X, y = check_task(X, labels, self.dim, self.classes)
        Y = heads_one_hot(y, self.classes)
        X = X.astype(np.float64)
        PX = self.Phi @ X.T  # Phi_{k-1} X^T  [D, n]
        K = np.eye(X.shape[0]) + X @ PX  # I + X Phi X^T  (symmetric PD)
        self.Phi -= PX @ sla.solve(K, PX.T, assume_a="pos")  # ACIL eq. (10), Woodbury
        self.Phi = (self.Phi + self.Phi.T) / 2  # keep it symmetric against rounding drift
        self._W += self.Phi @ (X.T @ (Y - X @ self._W))  # ACIL eq. (9)

    def solve(self) -> np.ndarray:
        return self.stats.solve(self.gamma)  # closed form only: the recursion keeps W itself

    def scores(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=np.float64) @ self.W

    def predict(self, X: np.ndarray) -> np.ndarray:
        return squeeze_heads(heads_argmax(self.scores(X), self.classes), self.classes)
