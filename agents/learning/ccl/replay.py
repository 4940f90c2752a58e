"""Replay oracle: the teacher sends retained training samples with its CPMs (Sec. IV-B)."""

from __future__ import annotations

import numpy as np

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState, finish


def replay_rows(teacher: TeacherState, n: int,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Up to n buffer rows per known class without replacement -> (row indices, labels)."""
    if teacher.replay_X is None or teacher.replay_y is None:
        raise ValueError("this strategy needs a teacher replay buffer (replay_X, replay_y)")
    idx, lab = [], []
    for c in teacher.classes:
        rows = np.flatnonzero(teacher.replay_y == c)
        take = rng.permutation(rows)[:n]
        idx.append(take)
        lab.append(np.full(take.size, c, np.int64))
    return np.concatenate(idx).astype(np.int64), np.concatenate(lab)


def replay_answer(teacher: TeacherState, n: int,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X, P, labels) of up to n real rows per known class. P is the teacher's CPM for the rows
    it learnt from itself; a row it holds second-hand gets the label it carries (one-hot):
    the model's CPM of a sample it only received is another model's copy, and relabelling real
    rows by a model at every hop compounded into collapse in a gossiping fleet (issue 30:
    0.85 -> 0.30 of the targets' top class right, fleet top-1 0.353 -> 0.150 with Replay)."""
    i, labels = replay_rows(teacher, n, rng)
    X = np.asarray(teacher.replay_X[i], np.float32)
    P = teacher.query(X) if X.shape[0] else np.zeros((0, teacher.num_classes), np.float32)
    if teacher.replay_first_hand is not None and X.shape[0]:
        second = i >= teacher.replay_first_hand
        if second.any():
            P = P.copy()
            P[second] = 0.0
            P[np.flatnonzero(second), labels[second]] = 1.0
    return X, P, labels


class ReplayStrategy(Strategy):
    """n retained samples per class (fewer if the buffer holds fewer: reported as shortfall;
    never repeated, since a duplicate costs bytes and adds no information)."""

    name = "replay"
    oracle = True

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        q0 = teacher.queries
        X, P, labels = replay_answer(teacher, req.n, rng)
        chosen = np.arange(X.shape[0])
        return finish(teacher, X, P, chosen, labels, req.n, False, teacher.queries - q0)
