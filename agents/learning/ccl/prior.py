"""Prior oracle: the student queries the teacher with its own retained samples (Sec. IV-B)."""

from __future__ import annotations

import numpy as np

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState, restricted_argmax


def make_queries(
    buffer_X: np.ndarray, buffer_y: np.ndarray, n: int, *, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Student side: up to n of its own samples per own class, without replacement.

    Returns (X [m, C] float32 to send, y [m] their true labels, kept locally).
    """
    if buffer_X.shape[0] != buffer_y.shape[0]:
        raise ValueError("buffer_X and buffer_y must have the same number of rows")
    rng = np.random.default_rng(seed)
    idx = [rng.permutation(np.flatnonzero(buffer_y == c))[:n] for c in np.unique(buffer_y)]
    i = np.concatenate(idx).astype(np.int64) if idx else np.zeros(0, np.int64)
    return np.asarray(buffer_X[i], np.float32), np.asarray(buffer_y[i], np.int64)


def answer_queries(teacher: TeacherState, X: np.ndarray) -> np.ndarray:
    """Teacher side: plain CPMs P(y|x) for explicit queries (float32 [m, C])."""
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[1] != teacher.num_classes:
        raise ValueError(f"queries must have shape [m, {teacher.num_classes}], got {X.shape}")
    return teacher.query(X.astype(np.float32))


def assemble(X: np.ndarray, P: np.ndarray, teacher_classes: np.ndarray, num_classes: int
             ) -> PseudoSet:
    """Student side: the answered queries as a PseudoSet labelled by the teacher's argmax."""
    tc = np.unique(np.asarray(teacher_classes, np.int64))
    labels = restricted_argmax(P, tc) if X.shape[0] else np.zeros(0, np.int64)
    return PseudoSet(num_classes, np.zeros((0, 10), np.int64), np.asarray(X, np.float32),
                     np.asarray(P, np.float32), labels.astype(np.int64))


class PriorStrategy(Strategy):
    """Student-side, the replacing reading: N per *student* class are sent *instead of* any
    generated query; the teacher only answers CPMs.

    Per-teacher-class counts are whatever the teacher's argmax makes of the student's samples
    (the paper's explanation of Prior's weak results); `run` is refused.
    """

    name = "prior"
    oracle = True
    student_side = True
    base: str = ""  # "": the student's samples are the only queries (today's reading)

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        raise ValueError("'prior' is student-side: send make_queries(...) and call answer_queries")


class PriorAdditionalRR(PriorStrategy):
    """The paper's wording (Sec. IV-B): the student's samples are *additional* queries, next to
    the teacher's N RR pseudo-samples per teacher class."""

    name = "prior-rr"
    base = "rr"


class PriorAdditionalEntropy(PriorStrategy):
    """As `prior-rr`, with Entropy as the generated part."""

    name = "prior-entropy"
    base = "entropy"
