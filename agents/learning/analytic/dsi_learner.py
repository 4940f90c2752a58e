"""What a DSI node or aggregator computes from the fleet's statistics: the DSI learners.

A learner turns the summed sufficient statistics (R = sum x x^T, Q = sum x y^T, count) into
the weights W [dim, classes] the fleet serves and evaluates. The built-in `ridge` is Appendix
A's closed form W = (R + lam I)^-1 Q, `acil` the same with ACIL's fixed gamma, `acil-reg`
ACIL-REG's GCV-chosen lambda (docs/dsi.md); installed plugins (agents.plugins, group
`ccl_fleet.learners`) may compute another W from the same statistics, so the fleet's exactness
check (W of the fleet = W of the pooled statistics) holds for them as well.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from agents.plugins import Plugin, Registry, adopter

from .acil import DEFAULT_GAMMA
from .acil_reg import gcv_solve
from .statistics import Statistics


class DsiLearner(ABC):
    """W from the fleet's statistics; `stats.R`, `stats.Q`, `stats.count` are what it reads."""

    name: ClassVar[str]

    @abstractmethod
    def solve(self, stats: Statistics, lam: float) -> np.ndarray:
        """Weights [stats.dim, stats.classes], finite; `lam` is the scenario's [dsi] lam."""


class Ridge(DsiLearner):
    """W = (R + lam I)^-1 Q, lam added once for the whole fleet (Appendix A, closed form)."""

    name = "ridge"

    def solve(self, stats: Statistics, lam: float) -> np.ndarray:
        return stats.solve(lam)


class Acil(DsiLearner):
    """ACIL's closed form W = (R + gamma I)^-1 Q with ACIL's gamma (acil.DEFAULT_GAMMA, fixed a
    priori): the in-process `acil.ACIL(form="closed")`; the scenario's lam is not read."""

    name = "acil"

    def solve(self, stats: Statistics, lam: float) -> np.ndarray:
        return stats.solve(DEFAULT_GAMMA)


class AcilReg(DsiLearner):
    """ACIL-REG's adaptive regularisation: lambda by GCV from the statistics alone
    (acil_reg.gcv_solve, one head). Its feature enhancement is on the nodes: the statistics
    are of the buffer layer ReLU(x B) ([dsi] buffer, buffer_seed), so W is what the in-process
    `acil_reg.ACILReg` computes on the same data; the scenario's lam is not read."""

    name = "acil-reg"

    def solve(self, stats: Statistics, lam: float) -> np.ndarray:
        return gcv_solve(stats, (stats.classes,))[0]


class LearnerFailed(ValueError):
    """A learner raised or answered weights of the wrong shape; the message names it."""


LEARNERS: Registry[DsiLearner] = Registry(
    "learner", adopter("learner", DsiLearner),
    [(Ridge.name, Ridge()), (Acil.name, Acil()), (AcilReg.name, AcilReg())])


def solve(name: str, stats: Statistics, lam: float) -> np.ndarray:
    """The learner `name`'s W, checked: float64 [dim, classes], finite (LearnerFailed if not;
    UnknownPlugin if there is no such learner here)."""
    p: Plugin[DsiLearner] = LEARNERS.info(name)
    try:
        W = p.obj.solve(stats, lam)
    except Exception as e:
        if p.builtin:
            raise
        raise LearnerFailed(f"learner {p.label()} raised {type(e).__name__}: {e}") from None
    W = np.asarray(W)
    if W.shape != (stats.dim, stats.classes) or W.dtype.kind != "f" or not np.isfinite(W).all():
        raise LearnerFailed(f"learner {p.label()} answered {W.dtype} {W.shape}; expected finite "
                            f"floats [{stats.dim}, {stats.classes}]")
    return W.astype(np.float64, copy=False)
