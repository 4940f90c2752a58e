"""Codec and protocol round trips, and refusal of malformed input."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import PROTOCOL_VERSION, keys
from protocol import arrays as A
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


@pytest.mark.parametrize("dtype", ["<f4", "<f2", "<f8", "<i8", "|u1"])
def test_array_round_trip(dtype):
    a = (np.arange(24).reshape(4, 6) / 7).astype(dtype)
    back = A.unpack(A.pack(a))
    assert back.dtype == a.dtype and back.shape == a.shape
    np.testing.assert_array_equal(back, a)


def test_array_big_endian_is_normalised():
    a = np.arange(5, dtype=">f4")
    packed = A.pack(a)
    assert packed.dtype == "<f4"
    np.testing.assert_array_equal(A.unpack(packed), a.astype("<f4"))


def test_cpm_query_round_trip_float16():
    x = np.random.default_rng(0).random((3, 10)).astype(np.float16)
    payload = encode(m.CpmQuery(x=A.pack(x)), **META)
    _, body = decode(payload)
    np.testing.assert_array_equal(A.unpack(body.x), x)


def test_nan_array_rejected_on_unpack():
    arr = A.pack(np.array([[1.0, np.nan]], dtype=np.float32))
    with pytest.raises(ValueError, match="NaN"):
        A.unpack(arr)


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
        (_raw(GOOD[:1] + ["cpm.query"] + GOOD[2:8] + [{"x": ["<f4", [2, 2], b"\0" * 3]}]),
         "invalid_body"),
        (_raw(GOOD[:1] + ["cpm.query"] + GOOD[2:8] + [{"x": ["|O", [1], b"\0"]}]),
         "invalid_body"),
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
