"""A living-fleet teacher answers the real rows it holds second-hand with the label they carry,
its own rows with its model's CPM (issue 30: relabelling real rows by a model at every hop
collapsed a gossiping fleet), and a student keeps each received real row once."""

from __future__ import annotations

import numpy as np

from agents.learning.ccl.base import ProgramRequest, TeacherState
from agents.learning.ccl.pipeline import StudentState, _unseen
from agents.learning.ccl.registry import run_program
from agents.learning.mlp import TrainConfig, train_supervised

C = D = 6  # inputs and outputs have one column per class (protocol.pseudo)


def _teacher(first_hand: int | None) -> TeacherState:
    rng = np.random.default_rng(0)
    X = rng.standard_normal((60, D)).astype(np.float32)
    y = np.repeat(np.arange(3), 20)
    model = train_supervised(X, y, C, seed=0, config=TrainConfig(hidden=16, steps=20))
    return TeacherState(model, np.arange(3), C, X, y, replay_first_hand=first_hand)


def _answer(t: TeacherState, strategy: str = "replay"):
    return run_program(ProgramRequest(strategy=strategy, n=20, seed=1, k=3), t)


def test_second_hand_rows_carry_their_label_first_hand_rows_the_cpm():
    mine = _answer(_teacher(None))  # every row its own: the CPM throughout (the paper's case)
    assert not np.isin(mine.P.max(1), [1.0]).all()
    mixed = _answer(_teacher(30))  # rows 30.. received from other robots
    X = _teacher(30).replay_X
    rows = [int(np.flatnonzero((X == x).all(1))[0]) for x in mixed.x_dense]
    second = np.array(rows) >= 30
    assert second.any() and (~second).any()
    onehot = np.eye(C, dtype=np.float32)[mixed.labels]
    assert np.array_equal(mixed.P[second], onehot[second])  # exactly the carried label
    assert np.allclose(mixed.P[~second], mine.P[~second])  # the teacher's own: unchanged
    mix = _answer(_teacher(30), "mixup")  # Mixup's replay rows follow the same rule
    dense = mix.x_dense
    for x, p, label in zip(dense, mix.P[-len(dense):], mix.labels[-len(dense):], strict=True):
        row = int(np.flatnonzero((X == x).all(1))[0])
        assert (row >= 30) == np.array_equal(p, np.eye(C, dtype=np.float32)[label])


def test_a_student_keeps_each_real_row_once():
    held = np.arange(12, dtype=np.float32).reshape(3, 4)
    back = held[[1]].astype(np.float16).astype(np.float32)  # its own row, sent back (f16)
    new = np.full((1, 4), 99.0, np.float32)
    got = _unseen(held, np.concatenate([back, new, new]))
    assert got.tolist() == [1]  # the row sent back and the repeat are not kept again
    s = StudentState(_teacher(None).model, np.arange(3), C, held, np.zeros(3, np.int64))
    assert s.own_rows == 3  # what it was given is its own
