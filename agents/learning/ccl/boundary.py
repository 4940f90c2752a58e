"""Boundary strategy (ours): class-conditional RR queries that mix in the student's known classes.

Uses the student's prior (its known-class support, sent declaratively as `student_classes`) to
place queries where student and teacher must disagree: rank 1 is a teacher class c, ranks 2..k
are drawn (without replacement) from the student's classes with probability `mix`, else from
the rest. The student, not knowing c, would answer with one of its own classes near the top;
the teacher answers c. Oversampled, filtered by the teacher's argmax == c and low entropy.
With no student classes (strategy "ccrr") it is class-conditional RR, the ablation.
"""

from __future__ import annotations

import numpy as np

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState, finish, select_per_class
from .features import entropy


def boundary_khot(
    rng: np.random.Generator, target: np.ndarray, num_classes: int, k: int,
    student_classes: np.ndarray, mix: float,
) -> np.ndarray:
    """k-hot rows [m, k]: rank 1 = target[i]; ranks 2..k by Gumbel-top-(k-1) sampling.

    Slot weights: mix/|S| for the student's classes S, (1-mix)/|rest| for the others.
    """
    m = target.size
    w = np.full(num_classes, 1.0)
    S = student_classes[student_classes < num_classes]
    if S.size and 0 < S.size < num_classes:
        rest = num_classes - S.size
        w[:] = (1.0 - mix) / rest
        w[S] = mix / S.size
    logw = np.log(np.clip(w, 1e-300, None))
    keys = logw[None, :] + rng.gumbel(size=(m, num_classes))
    keys[np.arange(m), target] = -np.inf
    rest_idx = np.argsort(-keys, axis=1, kind="stable")[:, : k - 1]
    return np.concatenate([target[:, None], rest_idx], axis=1).astype(np.int64)


class BoundaryStrategy(Strategy):
    """Per teacher class: rounds of n*oversample class-conditional candidates until n winners."""

    name = "boundary"
    uses_student = True

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        C, cl = teacher.num_classes, teacher.classes
        S = np.asarray(req.student_classes if self.uses_student else (), np.int64)
        S = np.setdiff1d(S, cl)  # shared classes are the teacher's to describe
        q0 = teacher.queries
        xs, ps = [], []
        wins = np.zeros(cl.size, np.int64)
        todo = cl
        for _ in range(req.max_rounds):
            target = np.repeat(todo, req.n * req.oversample)
            x = boundary_khot(rng, target, C, req.k, S, req.mix)
            p = teacher.query_khot(x)
            xs.append(x)
            ps.append(p)
            wins += np.bincount(np.argmax(p[:, cl], axis=1), minlength=cl.size)
            todo = cl[wins < req.n]
            if todo.size == 0:
                break
        x, P = np.concatenate(xs), np.concatenate(ps)
        chosen, labels = select_per_class(P, cl, req.n, score=entropy(P))
        return finish(teacher, x, P, chosen, labels, req.n, True, teacher.queries - q0)


class ClassConditionalRR(BoundaryStrategy):
    """Ablation of Boundary without student information: rank 1 = teacher class, rest uniform."""

    name = "ccrr"
    uses_student = False
