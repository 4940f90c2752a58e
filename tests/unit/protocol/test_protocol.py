"""Codec and protocol round trips, and refusal of malformed input."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import PROTOCOL_VERSION, ccl, keys, pseudo
from protocol import messages as m
from protocol.envelope import ProtocolError, decode, encode

META = dict(run="run1", src="student0", dst="teacher1", seq=7, stage=2, t=123456789)


def test_envelope_round_trip_and_plain_msgpack_view():
    body = m.ClassesReply(classes=[3, 1, 4], num_classes=10)
    payload = encode(body, **META)
    env, got = decode(payload, run="run1", dst="teacher1")
    assert got == body
    assert (env.v, env.kind, env.src, env.dst, env.seq, env.stage, env.t) == (
        PROTOCOL_VERSION, m.CLASSES_REPLY, "student0", "teacher1", 7, 2, 123456789)
    # A third-party client with plain msgpack sees the documented layout.
    plain = msgpack.unpackb(payload)
    assert plain == [PROTOCOL_VERSION, "classes.reply", "run1", "student0", "teacher1", 7, 2,
                     123456789, {"classes": [3, 1, 4], "num_classes": 10}]


@pytest.mark.parametrize("x_enc", ["f16", "f32"])
def test_cpm_query_round_trip(x_enc):
    x = np.random.default_rng(0).random((3, 10)).astype(np.float32)
    block = pseudo.encode_queries(x, num_classes=10, x_enc=x_enc)
    payload = encode(ccl.CpmQuery(queries=block, p_enc="f16", p_k=10), **META)
    _, body = decode(payload)
    back = pseudo.decode_queries(body.queries)
    np.testing.assert_allclose(back, x, rtol=1e-3 if x_enc == "f16" else 0)


def test_program_reply_keeps_bytes_and_the_documented_layout():
    P = np.full((2, 10), 0.1, np.float32)
    khot = pseudo.encode_pseudo(np.array([[1, 2], [3, 4]]), P, num_classes=10, x_enc="khot",
                                p_enc="f16")
    dense = pseudo.encode_pseudo(np.zeros((0, 10), np.float32), P[:0], num_classes=10,
                                 x_enc="f16", p_enc="f16")
    body = ccl.PseudoReply(classes=[1, 3], pseudo=ccl.PseudoWire(
        C=10, khot=khot, dense=dense, khot_counts=[1, 1], dense_counts=[0, 0]), shortfall={},
        queries=4)
    payload = encode(body, **META)
    _, got = decode(payload)
    assert got == body
    block = {"n": 2, "C": 10, "k": 2, "x_enc": "khot", "p_enc": "f16", "p_k": 10,
             "x": khot.x, "p": khot.p}
    assert msgpack.unpackb(payload, strict_map_key=False)[8] == {
        "classes": [1, 3], "pseudo": {"C": 10, "khot": block, "dense": {
            "n": 0, "C": 10, "k": 0, "x_enc": "f16", "p_enc": "f16", "p_k": 10, "x": b"",
            "p": b""}, "khot_counts": [1, 1], "dense_counts": [0, 0]},
        "shortfall": {}, "queries": 4}


def _program_query(request: dict) -> bytes:
    return msgpack.packb([PROTOCOL_VERSION, "program.query", "run1", "student0", "teacher1", 0,
                          1, 1, {"request": request, "x_dense": "f16", "p_enc": "f16",
                                 "p_k": 10}])


def test_program_request_is_a_typed_body_with_defaults():
    _, body = decode(_program_query({"strategy": "rr", "n": 10, "seed": 1}))
    assert body.request == ccl.ProgramRequest(strategy="rr", n=10, seed=1)
    assert (body.request.k, body.request.max_rounds, body.request.mix) == (10, 8, 0.5)
    # The request travels as a map of every field, in the documented order.
    req = ccl.ProgramRequest("boundary", 5, seed=3, student_classes=(9, 2))
    query = ccl.ProgramQuery(request=req, x_dense="f16", p_enc="f16", p_k=10)
    plain = msgpack.unpackb(encode(query, **META))[8]["request"]
    assert list(plain) == ["strategy", "n", "k", "oversample", "seed", "r", "base",
                           "max_rounds", "student_classes", "mix"]
    assert plain["student_classes"] == [2, 9]


@pytest.mark.parametrize("request_,match", [
    ({"strategy": "rr"}, "missing required field `n`"),
    ({"strategy": "rr", "n": 0}, "field 'n' must be an int in \\[1, 10000\\]"),
    ({"strategy": "rr", "n": 3, "mix": 2.0}, "field 'mix'"),
    ({"strategy": "rr", "n": "3"}, "Expected `int`, got `str` - at `\\$.request.n`"),
    ({"strategy": "rr", "n": True}, "Expected `int`, got `bool`"),
    ({"strategy": "rr", "n": 3, "student_classes": [1, 1]}, "student_classes"),
    ({"strategy": "rr", "n": 3, "code": "import os"}, "unknown field `code`"),
    ({"strategy": "", "n": 3}, "strategy"),
])
def test_invalid_program_requests_are_invalid_bodies_named_in_protocol_terms(request_, match):
    with pytest.raises(ProtocolError, match=match) as e:
        decode(_program_query(request_))
    assert e.value.code == "invalid_body"
    assert "__init__" not in e.value.detail and "Traceback" not in e.value.detail


def _raw(env_list) -> bytes:
    return msgpack.packb(env_list)


GOOD = [PROTOCOL_VERSION, "classes.query", "run1", "student0", "teacher1", 0, 0, 1, {}]


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (b"", "malformed"),
        (b"\xc1garbage", "malformed"),
        (_raw(GOOD[:5]), "malformed"),
        (_raw([str(PROTOCOL_VERSION)] + GOOD[1:]), "malformed"),
        (_raw([PROTOCOL_VERSION + 1] + GOOD[1:]), "bad_version"),
        (_raw(GOOD[:2] + ["other-run"] + GOOD[3:]), "wrong_run"),
        (_raw(GOOD[:4] + ["teacher2"] + GOOD[5:]), "wrong_receiver"),
        (_raw(GOOD[:1] + ["weights.dump"] + GOOD[2:]), "unknown_kind"),
        (_raw(GOOD[:1] + ["control.shutdown"] + GOOD[2:]), "unexpected_kind"),
        (_raw(GOOD[:8] + [{"extra": 1}]), "invalid_body"),
        (_raw(GOOD[:1] + ["cpm.query"] + GOOD[2:8] + [{"queries": {"n": "2"}}]),
         "invalid_body"),
        (_raw(GOOD[:1] + ["cpm.query"] + GOOD[2:8] + [{"queries": [1, 2, 3]}]),
         "invalid_body"),
        (_raw(GOOD[:1] + ["cpm.query"] + GOOD[2:8] +
              [{"queries": {"n": 1, "C": 10, "k": 0, "x_enc": "f16", "x": b""},
                "p_enc": "f64"}]), "invalid_body"),
        (_raw(GOOD[:1] + ["classes.reply"] + GOOD[2:8] +
              [{"classes": [1, 99], "num_classes": 10}]), "invalid_body"),
        (b"\x00" * 2000, "too_large"),
    ],
)
def test_malformed_input_gets_typed_error(payload, code):
    with pytest.raises(ProtocolError) as ei:
        decode(payload, run="run1", dst="teacher1",
               accept={"classes.query", "cpm.query", "classes.reply"}, max_bytes=1000)
    assert ei.value.code == code
    assert ei.value.code in m.ERROR_CODES


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_the_decoder(data):
    try:
        decode(data, run="run1")
    except ProtocolError as e:
        assert e.code in m.ERROR_CODES


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 99), unique=True, max_size=20), st.integers(0, 2**31))
def test_classes_reply_round_trip_property(classes, seq):
    body = m.ClassesReply(classes=classes, num_classes=100)
    env, got = decode(encode(body, run="r", src="a", dst="b", seq=seq, stage=0, t=0))
    assert got == body and env.seq == seq


def test_keys_are_scoped_by_run_and_reject_wildcards():
    assert keys.key("run1", "teacher1", keys.CPM) == "fleet/run1/teacher1/cpm"
    assert keys.parse("fleet/run1/teacher1/cpm") == ("run1", "teacher1", "cpm")
    for bad in ("a/b", "*", "**", "x$y", ""):
        with pytest.raises(ValueError):
            keys.key(bad, "teacher1", keys.CPM)
    with pytest.raises(ValueError):
        keys.key("run1", "teacher1", "weights")


def test_encode_refuses_unregistered_body():
    class Secret(m.Body):
        weights: list[float]

    with pytest.raises(TypeError):
        encode(Secret(weights=[1.0]), **META)
