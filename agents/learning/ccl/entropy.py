"""Entropy strategy: oversampled RR queries, keep the N of lowest CPM entropy H (Sec. IV-B)."""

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
from .features import entropy, random_khot


class EntropyStrategy(Strategy):
    """Generate `oversample` x as many RR candidates; per class keep the n lowest-entropy ones.

    Low H(P(y|x)) is taken as evidence of membership in the teacher's training set.
    """

    name = "entropy"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        C, K = teacher.num_classes, teacher.classes.size
        q0 = teacher.queries
        x, P = generate_until(lambda r, m: random_khot(r, m, C, req.k), teacher.query_khot, rng,
                              teacher.classes, req.n * req.oversample,
                              req.n * K * req.oversample, req.max_rounds)
        chosen, labels = select_per_class(P, teacher.classes, req.n, score=entropy(P))
        return finish(teacher, x, P, chosen, labels, req.n, True, teacher.queries - q0)
