"""A living robot's class memory (issue 30): own rows anchor, provenance picks who describes a
class, the memory is bounded, and a stage that learns nothing keeps the model."""

from __future__ import annotations

import numpy as np

from agents.learning.ccl.base import ProgramRequest, PseudoSet
from agents.learning.ccl.memory import ClassMemory, MemoryRule
from agents.learning.ccl.pipeline import StudentState, ccl_stage
from agents.learning.mlp import TrainConfig, train_supervised

C = 6


def _rows(c: int, m: int, value: float) -> PseudoSet:
    X = np.full((m, C), value, np.float32)
    P = np.zeros((m, C), np.float32)
    P[:, c] = 1.0
    return PseudoSet(C, np.zeros((0, 10), np.int64), X, P, np.full(m, c, np.int64))


def _memory(rule: MemoryRule) -> ClassMemory:
    X = np.arange(30 * C, dtype=np.float32).reshape(30, C)
    y = np.repeat([0, 1], 15)
    return ClassMemory.first_hand(X, y, C, rule, seed=0)


def test_own_rows_are_bounded_labelled_and_first_hand():
    mem = _memory(MemoryRule(per_class=10))
    assert {c: k.X.shape[0] for c, k in mem.own.items()} == {0: 10, 1: 10}
    assert mem.hops() == {0: 0, 1: 0}
    X, P = mem.training_set()
    assert X.shape == (20, C) and np.array_equal(P.argmax(1), np.repeat([0, 1], 10))
    no_anchor = ClassMemory.first_hand(np.zeros((4, C), np.float32), np.array([0, 0, 1, 1]), C,
                                       MemoryRule(anchor=False), seed=0)
    assert no_anchor.training_set()[0].shape[0] == 0  # own classes: rebuilt by the stage


def test_provenance_takes_fewer_hops_tops_up_equal_and_refuses_more():
    mem = _memory(MemoryRule(per_class=4))
    a = mem.absorb(_rows(2, 3, 1.0), np.array([2]), {2: 1}, real=False)  # through 2 hops
    assert a is not None and a.hops() == {0: 0, 1: 0, 2: 2}
    worse = a.absorb(_rows(2, 3, 5.0), np.array([2]), {2: 3}, real=False)
    assert worse is None  # knows it through more hops: nothing learnt
    same = a.absorb(_rows(2, 3, 7.0), np.array([2]), {2: 1}, real=False)
    assert same is not None and same.received[2].X.shape[0] == 4  # topped up to the budget
    assert same.absorb(_rows(2, 3, 8.0), np.array([2]), {2: 1}, real=False) is None  # full
    better = same.absorb(_rows(2, 2, 9.0), np.array([2]), {2: 0}, real=False)
    assert better is not None and better.hops()[2] == 1
    assert np.all(better.received[2].X == 9.0)  # replaced, not mixed with the worse copy
    # a first-hand class stays first-hand; the teacher's view of it is added, not replacing
    own = better.absorb(_rows(0, 2, 3.0), np.array([0]), {0: 0}, real=False)
    assert own is not None and own.hops()[0] == 0 and own.own[0].X.shape[0] == 4


def test_without_provenance_the_newest_answer_describes_the_class():
    mem = _memory(MemoryRule(per_class=4, provenance=False))
    a = mem.absorb(_rows(2, 3, 1.0), np.array([2]), {2: 0}, real=False)
    b = a.absorb(_rows(2, 3, 5.0), np.array([2]), {2: 6}, real=False)
    assert b is not None and b.hops()[2] == 7 and np.all(b.received[2].X == 5.0)


def test_a_memory_stage_that_learns_nothing_keeps_the_student():
    mem = _memory(MemoryRule(per_class=4))
    X, P = mem.training_set()
    model = train_supervised(X, P.argmax(1), C, seed=0, config=TrainConfig(hidden=8, steps=5))
    s = StudentState(model, np.array([0, 1]), C, memory=mem)
    req = ProgramRequest(strategy="rr", n=3, seed=0, k=3)
    cfg = TrainConfig(hidden=8, steps=5)
    first = ccl_stage(s, _rows(2, 3, 1.0), np.array([2]), strategy_req=req, seed=1,
                      config=cfg, teacher_hops={2: 0}).student
    assert first is not s and first.known.tolist() == [0, 1, 2] and first.hops()[2] == 1
    again = ccl_stage(first, _rows(2, 3, 1.0), np.array([2]), strategy_req=req, seed=2,
                      config=cfg, teacher_hops={2: 4}).student
    assert again is first  # a worse copy of what it knows: no new model
    assert first.memory is not None and first.memory.rows <= 2 * 4 * C


def test_without_anchor_own_classes_are_rebuilt_from_the_model():
    mem = _memory(MemoryRule(per_class=4, anchor=False))
    X, P = _memory(MemoryRule(per_class=4)).training_set()
    model = train_supervised(X, P.argmax(1), C, seed=0, config=TrainConfig(hidden=8, steps=5))
    s = StudentState(model, np.array([0, 1]), C, memory=mem)
    res = ccl_stage(s, _rows(2, 3, 1.0), np.array([2]),
                    strategy_req=ProgramRequest(strategy="rr", n=3, seed=0, k=3), seed=1,
                    config=TrainConfig(hidden=8, steps=5), teacher_hops={2: 0})
    assert sorted(res.self_pseudo.per_class()) == [0, 1]  # I(M) of its own classes
    assert res.distill_samples == 3 + res.self_pseudo.n
