"""US strategy: L1-normalised uniform queries (paper Sec. IV-B, eq. x_i = u_i / ||u_i||_1)."""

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
from .features import uniform_simplex


class UniformStrategy(Strategy):
    """Dense uniform simplex queries, labelled by the teacher's argmax, n kept per class."""

    name = "us"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        C, K = teacher.num_classes, teacher.classes.size
        q0 = teacher.queries
        x, P = generate_until(lambda r, m: uniform_simplex(r, m, C), teacher.query, rng,
                              teacher.classes, req.n, req.n * K, req.max_rounds)
        chosen, labels = select_per_class(P, teacher.classes, req.n)
        return finish(teacher, x, P, chosen, labels, req.n, False, teacher.queries - q0)
