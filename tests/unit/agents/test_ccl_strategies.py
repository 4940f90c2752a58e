"""Query programs: N per known class, determinism, oracle/prior rules, request validation."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from agents.learning.ccl.base import ProgramRequest, TeacherState, select_per_class
from agents.learning.ccl.features import entropy, to_rrf
from agents.learning.ccl.prior import answer_queries, make_queries
from agents.learning.ccl.registry import REGISTRY, run_program
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.mlp import TrainConfig, train_supervised

C = 36
CLASSES = np.array([1, 5, 9, 14, 20, 33])
CFG = TrainConfig(hidden=64, steps=60)


@pytest.fixture(scope="module")
def teacher_parts():
    sessions, _ = synthetic_sessions(C, 1, 12, seed=0)
    X, y = sessions[0]
    m = np.isin(y, CLASSES)
    X, y = to_rrf(X[m], 10), y[m]
    return train_supervised(X, y, C, seed=0, config=CFG), X, y


def _teacher(parts, replay: bool = True) -> TeacherState:
    model, X, y = parts
    return TeacherState(model, CLASSES, C, X if replay else None, y if replay else None)


@pytest.mark.parametrize("name", ["us", "rr", "entropy", "mixup", "boundary", "ccrr"])
def test_generative_strategies_reach_n_per_class(teacher_parts, name: str) -> None:
    n = 7
    req = ProgramRequest(name, n, seed=3, student_classes=(0, 2, 3))
    ps = run_program(req, _teacher(teacher_parts))
    assert ps.shortfall == {}
    assert ps.per_class() == {int(c): n for c in CLASSES}
    assert ps.n == n * CLASSES.size
    np.testing.assert_allclose(ps.P.sum(1), 1.0, rtol=1e-5)
    assert ps.queries >= ps.n
    if name in ("rr", "entropy", "boundary", "ccrr"):
        assert ps.x_khot.shape == (ps.n, 10) and ps.x_dense.shape[0] == 0
    if name == "us":
        assert ps.x_dense.shape == (ps.n, C)
        np.testing.assert_allclose(ps.x_dense.sum(1), 1.0, rtol=1e-5)  # L1-normalised
        assert np.all(ps.x_dense >= 0)


def test_programs_are_deterministic_given_seed(teacher_parts) -> None:
    for name in REGISTRY:
        if REGISTRY[name].student_side:  # the prior family: the student's queries, no program
            continue
        a = run_program(ProgramRequest(name, 5, seed=11), _teacher(teacher_parts))
        b = run_program(ProgramRequest(name, 5, seed=11), _teacher(teacher_parts))
        assert np.array_equal(a.x_khot, b.x_khot) and np.array_equal(a.x_dense, b.x_dense)
        assert np.array_equal(a.P, b.P) and np.array_equal(a.labels, b.labels)


def test_rr_rows_are_distinct_random_ranks(teacher_parts) -> None:
    ps = run_program(ProgramRequest("rr", 5, seed=0), _teacher(teacher_parts))
    s = np.sort(ps.x_khot, axis=1)
    assert np.all(s[:, 1:] != s[:, :-1]) and ps.x_khot.max() < C


def test_entropy_keeps_lower_entropy_than_rr(teacher_parts) -> None:
    t = _teacher(teacher_parts)
    rr = run_program(ProgramRequest("rr", 6, seed=1), t)
    en = run_program(ProgramRequest("entropy", 6, seed=1, oversample=6), t)
    assert entropy(en.P).mean() < entropy(rr.P).mean()
    assert en.queries > rr.queries


def test_boundary_puts_teacher_class_first_and_student_classes_after(teacher_parts) -> None:
    student = (0, 2, 3, 4)
    ps = run_program(ProgramRequest("boundary", 6, seed=2, student_classes=student, mix=1.0),
                     _teacher(teacher_parts))
    assert np.all(np.isin(ps.x_khot[:, 0], CLASSES))
    # With mix = 1 the four student classes fill ranks 2..5 of every row.
    assert np.all(np.isin(ps.x_khot[:, 1:5], student))


def test_replay_sends_real_samples_and_reports_shortfall(teacher_parts) -> None:
    t = _teacher(teacher_parts)
    ps = run_program(ProgramRequest("replay", 5, seed=0), t)
    assert ps.per_class() == {int(c): 5 for c in CLASSES}
    rows = {r.tobytes() for r in t.replay_X}
    assert all(r.tobytes() in rows for r in ps.x_dense)
    big = run_program(ProgramRequest("replay", 50, seed=0), t)  # buffer holds 12 per class
    assert big.shortfall == {int(c): 50 - 12 for c in CLASSES}
    assert big.n == 12 * CLASSES.size  # no repeats


def test_mixup_has_r_replay_rows_per_class(teacher_parts) -> None:
    ps = run_program(ProgramRequest("mixup", 6, r=2, seed=0), _teacher(teacher_parts))
    (_, _), (_, dense_labels) = ps.split_rows()
    assert ps.x_dense.shape[0] == 2 * CLASSES.size and ps.x_khot.shape[0] == 4 * CLASSES.size
    assert {int(c): int((dense_labels == c).sum()) for c in CLASSES} == {int(c): 2 for c in CLASSES}
    assert ps.per_class() == {int(c): 6 for c in CLASSES}


def test_oracles_need_a_buffer_and_prior_is_student_side(teacher_parts) -> None:
    t = _teacher(teacher_parts, replay=False)
    for name in ("replay", "mixup"):
        with pytest.raises(ValueError, match="replay buffer"):
            run_program(ProgramRequest(name, 3), t)
    with pytest.raises(ValueError, match="student-side"):
        run_program(ProgramRequest("prior", 3), t)
    with pytest.raises(ValueError, match="unknown strategy"):
        run_program(ProgramRequest("gradient_ascent", 3), t)


def test_prior_queries_n_per_student_class(teacher_parts) -> None:
    _, X, y = teacher_parts
    Q, qy = make_queries(X, y, 4, seed=0)
    assert {int(c): int((qy == c).sum()) for c in np.unique(qy)} == {int(c): 4 for c in CLASSES}
    P = answer_queries(_teacher(teacher_parts), Q)
    assert P.shape == (Q.shape[0], C)
    with pytest.raises(ValueError, match="queries must have shape"):
        answer_queries(_teacher(teacher_parts), Q[:, :5])


def test_select_per_class_tops_up_a_class_that_never_wins() -> None:
    # Class 2 never wins the argmax; it is topped up with the candidates of highest P(2|x).
    P = np.array([[0.7, 0.2, 0.1], [0.6, 0.1, 0.3], [0.2, 0.7, 0.1], [0.1, 0.6, 0.3],
                  [0.5, 0.1, 0.4]])
    chosen, labels = select_per_class(P, np.array([0, 1, 2]), 1)
    assert list(zip(chosen.tolist(), labels.tolist(), strict=True)) == [(0, 0), (2, 1), (4, 2)]


def test_request_validation_and_wire_round_trip() -> None:
    r = ProgramRequest("boundary", 10, seed=5, student_classes=(7, 3))
    assert r.student_classes == (3, 7)
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(r), type=ProgramRequest) == r
    for bad in (dict(n=0), dict(n=10**6), dict(k=0), dict(seed=-1), dict(base="us"),
                dict(mix=1.5), dict(student_classes=(1, 1)), dict(max_rounds=0)):
        with pytest.raises(ValueError):
            ProgramRequest("rr", **{"n": 3, **bad})
    with pytest.raises(msgspec.ValidationError, match="unknown field `code`"):
        msgspec.convert({"strategy": "rr", "n": 3, "code": "import os"}, ProgramRequest)
