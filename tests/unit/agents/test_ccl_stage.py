"""A CCL stage: wire round trip teacher -> student, self-inversion, distillation gains."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from msgspec.structs import replace

from agents.learning.ccl.base import ProgramRequest, TeacherState
from agents.learning.ccl.features import to_rrf
from agents.learning.ccl.pipeline import (
    StudentState,
    ccl_stage,
    ccl_stage_model,
    make_request,
    prior_queries,
    prior_receive,
    student_receive,
    teacher_answer,
    teacher_serve,
)
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.ccl.wire import WireEncoding, predicted_set_bytes, wire_bytes
from agents.learning.mlp import TrainConfig, evaluate, train_supervised
from protocol.ccl import PseudoReply

C = 36
CFG = TrainConfig(hidden=128, steps=150)
A = np.array([0, 4, 8, 12, 16, 20])  # student's classes
B = np.array([2, 6, 10, 24, 28, 32])  # teacher's classes


@pytest.fixture(scope="module")
def world():
    sessions, (Xt, yt) = synthetic_sessions(C, 2, 20, seed=1)
    def part(s, cl):
        X, y = sessions[s]
        m = np.isin(y, cl)
        return to_rrf(X[m], 10), y[m]
    XA, yA = part(0, A)
    XB, yB = part(1, B)
    student = StudentState(train_supervised(XA, yA, C, seed=0, config=CFG), A, C, XA, yA)
    teacher = TeacherState(train_supervised(XB, yB, C, seed=1, config=CFG), B, C, XB, yB)
    return student, teacher, to_rrf(Xt, 10), yt


def _acc(model, X, y, classes) -> float:
    m = np.isin(y, classes)
    return evaluate(model, X[m], y[m])[0]


def test_serve_receive_through_msgpack_with_exact_bytes(world) -> None:
    student, teacher, _, _ = world
    enc = WireEncoding(p="topk", p_k=5)
    req = make_request("mixup", 4, student, seed=9)
    body = msgspec.msgpack.encode(teacher_serve(teacher, req, enc))
    ps, tc = student_receive(msgspec.msgpack.decode(body, type=PseudoReply))
    assert np.array_equal(tc, B)
    assert ps.per_class() == {int(c): 4 for c in B}
    kh, de = ps.x_khot.shape[0], ps.x_dense.shape[0]
    assert (kh, de) == (3 * B.size, 1 * B.size)  # R = 1 replay row per class
    reply = teacher_serve(teacher, req, enc)
    assert wire_bytes(reply.pseudo) == predicted_set_bytes(kh, de, C, 10, enc)


def test_boundary_request_carries_student_classes_only_for_boundary(world) -> None:
    student, _, _, _ = world
    assert make_request("boundary", 3, student, seed=0).student_classes == tuple(A)
    assert make_request("rr", 3, student, seed=0).student_classes == ()


def test_distillation_learns_teacher_classes_and_keeps_own(world) -> None:
    student, teacher, Xt, yt = world
    enc = WireEncoding()
    before_B = _acc(student.model, Xt, yt, B)
    before_A = _acc(student.model, Xt, yt, A)
    for name in ("rr", "boundary"):
        req = make_request(name, 30, student, seed=4)
        ps, tc = student_receive(teacher_serve(teacher, req, enc))
        res = ccl_stage(student, ps, tc, strategy_req=req, seed=5, config=CFG)
        after_B = _acc(res.student.model, Xt, yt, B)
        after_A = _acc(res.student.model, Xt, yt, A)
        assert before_B == 0.0  # never seen
        assert after_B > 0.3, (name, after_B)  # learnt from the black box
        if name == "boundary":  # ours describes each class by its owner: little forgetting
            assert after_A > 0.5 * before_A, (name, after_A, before_A)
        assert np.array_equal(res.student.known, np.union1d(A, B))
        assert res.self_pseudo.per_class() == {int(c): 30 for c in A}
        assert res.distill_samples == 30 * (A.size + B.size)


def test_prior_flow_and_buffer_rules(world) -> None:
    student, teacher, _, _ = world
    enc = WireEncoding(x_dense="f32")
    X, q = prior_queries(student, 3, seed=0, enc=enc)
    ps, tc = prior_receive(X, teacher_answer(teacher, q, enc), C)
    assert ps.n == 3 * A.size and np.all(np.isin(ps.labels, B))
    req = ProgramRequest("prior", 3, seed=1)
    res = ccl_stage(student, ps, tc, strategy_req=req, seed=2, config=CFG)
    assert res.self_pseudo.x_dense.shape[0] == 3 * A.size  # own samples (replay on itself)
    assert res.student.buffer_X.shape == student.buffer_X.shape  # Prior keeps no teacher rows
    no_buf = StudentState(student.model, A, C)
    with pytest.raises(ValueError, match="retained samples"):
        prior_queries(no_buf, 3, seed=0, enc=enc)


def test_replay_stage_retains_received_rows(world) -> None:
    student, teacher, _, _ = world
    req = make_request("replay", 2, student, seed=0)
    ps, tc = student_receive(teacher_serve(teacher, req, WireEncoding()))
    res = ccl_stage(student, ps, tc, strategy_req=req, seed=0, config=CFG)
    assert res.student.buffer_X.shape[0] == student.buffer_X.shape[0] + 2 * B.size
    assert set(np.unique(res.student.buffer_y)) == set(A) | set(B)


def test_malformed_reply_rejected(world) -> None:
    student, teacher, _, _ = world
    reply = teacher_serve(teacher, make_request("rr", 2, student, seed=0), WireEncoding())
    with pytest.raises(ValueError, match="classes"):
        student_receive(replace(reply, classes=[]))
    with pytest.raises(ValueError, match="classes"):
        student_receive(replace(reply, classes=[B[0], B[0]]))
    kh = replace(reply.pseudo.khot, x=reply.pseudo.khot.x[:-1])
    with pytest.raises(ValueError, match="bytes"):
        student_receive(replace(reply, pseudo=replace(reply.pseudo, khot=kh)))
    cut = replace(reply.pseudo, khot_counts=reply.pseudo.khot_counts[:-1])
    with pytest.raises(ValueError, match="khot_counts"):
        student_receive(replace(reply, pseudo=cut))


def test_model_level_wrapper_matches_ccl_stage(world) -> None:
    student, teacher, _, _ = world
    req = make_request("entropy", 5, student, seed=1)
    ps, tc = student_receive(teacher_serve(teacher, req, WireEncoding()))
    model, known = ccl_stage_model(student.model, student.known, ps, tc, strategy_req=req,
                                   seed=2, config=CFG)
    ref = ccl_stage(StudentState(student.model, student.known, C), ps, tc, strategy_req=req,
                    seed=2, config=CFG).student
    from agents.learning.mlp import state_digest

    assert state_digest(model) == state_digest(ref.model)
    assert np.array_equal(known, ref.known)
