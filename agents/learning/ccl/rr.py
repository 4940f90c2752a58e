"""RR strategy: sparse k-hot reciprocal-rank queries f^RR(u/||u||_1) (paper Sec. IV-B, V-A (7))."""

from __future__ import annotations

import numpy as np

from .base import (
    ProgramRequest,
    PseudoSet,
    Strategy,
    TeacherState,
    finish,
    generate_until,
    select_per_class,
)
from .features import random_khot


class RRStrategy(Strategy):
    """k-hot RR queries in generation order, labelled by the teacher's argmax, n per class."""

    name = "rr"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        C, K = teacher.num_classes, teacher.classes.size
        q0 = teacher.queries
        x, P = generate_until(lambda r, m: random_khot(r, m, C, req.k), teacher.query_khot, rng,
                              teacher.classes, req.n, req.n * K, req.max_rounds)
        chosen, labels = select_per_class(P, teacher.classes, req.n)
        return finish(teacher, x, P, chosen, labels, req.n, True, teacher.queries - q0)
