"""Replay oracle: the teacher sends retained training samples with its CPMs (Sec. IV-B)."""

from __future__ import annotations

import numpy as np

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState, finish


def replay_pick(teacher: TeacherState, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Up to n buffer rows per known class without replacement -> (X, labels)."""
    if teacher.replay_X is None or teacher.replay_y is None:
        raise ValueError("this strategy needs a teacher replay buffer (replay_X, replay_y)")
    idx, lab = [], []
    for c in teacher.classes:
        rows = np.flatnonzero(teacher.replay_y == c)
        take = rng.permutation(rows)[:n]
        idx.append(take)
        lab.append(np.full(take.size, c, np.int64))
    i = np.concatenate(idx).astype(np.int64)
    return np.asarray(teacher.replay_X[i], np.float32), np.concatenate(lab)


class ReplayStrategy(Strategy):
    """n retained samples per class (fewer if the buffer holds fewer: reported as shortfall;
    never repeated, since a duplicate costs bytes and adds no information)."""

    name = "replay"
    oracle = True

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        q0 = teacher.queries
        X, labels = replay_pick(teacher, req.n, rng)
        P = teacher.query(X) if X.shape[0] else np.zeros((0, teacher.num_classes), np.float32)
        chosen = np.arange(X.shape[0])
        return finish(teacher, X, P, chosen, labels, req.n, False, teacher.queries - q0)
