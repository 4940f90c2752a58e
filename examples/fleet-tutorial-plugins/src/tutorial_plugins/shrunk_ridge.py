"""The `shrunk-ridge` DSI learner: ridge whose lambda grows with the statistics' scale.

W = (R + lam * tr(R) / d * I)^-1 Q: the same sufficient statistics as the built-in ridge
(Appendix A), so the fleet's W still equals the W of the pooled statistics, with a penalty
that follows the size of R (a fleet that has seen ten times the frames gets ten times the
lambda, i.e. the same relative shrinkage).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from agents.learning.analytic.dsi_learner import DsiLearner
from agents.learning.analytic.statistics import Statistics


class ShrunkRidge(DsiLearner):
    name = "shrunk-ridge"

    def solve(self, stats: Statistics, lam: float) -> np.ndarray:
        R, Q = stats.R, stats.Q  # dim x dim and dim x classes, float64
        d = R.shape[0]
        scale = max(float(np.trace(R)) / d, 1e-12)  # mean variance of a descriptor entry
        R[np.diag_indices(d)] += lam * scale
        return sla.solve(R, Q, assume_a="pos")
