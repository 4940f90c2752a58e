"""protocol.pseudo: exact byte counts, round trips, strict validation of received data."""

from __future__ import annotations

import itertools

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.pseudo import (
    PseudoBlock,
    decode_cpms,
    decode_pseudo,
    decode_queries,
    encode_cpms,
    encode_pseudo,
    encode_queries,
    index_bits,
    khot_row_bytes,
    khot_to_dense,
    pack_indices,
    predicted_bytes,
    unpack_indices,
)


def _khot(rng: np.random.Generator, n: int, C: int, k: int) -> np.ndarray:
    return np.argsort(rng.random((n, C)), axis=1)[:, :k].astype(np.int64)


def _cpm(rng: np.random.Generator, n: int, C: int) -> np.ndarray:
    z = rng.standard_normal((n, C)) * 3
    P = np.exp(z - z.max(1, keepdims=True))
    return (P / P.sum(1, keepdims=True)).astype(np.float32)


def test_khot_100_classes_k10_is_70_bits_in_9_bytes() -> None:
    assert index_bits(100) == 7 and khot_row_bytes(10, 100) == 9
    assert 9 * 8 < 128  # the paper: a 100-dim k-hot RRF sample costs less than 128 bits
    rng = np.random.default_rng(0)
    idx = _khot(rng, 50, 100, 10)
    assert len(pack_indices(idx, 100)) == 50 * 9


def test_index_bits_edges() -> None:
    assert [index_bits(c) for c in (2, 3, 4, 5, 128, 129, 256)] == [1, 2, 2, 3, 7, 8, 8]


@pytest.mark.parametrize("x_enc,p_enc", list(itertools.product(["khot", "f16", "f32"],
                                                                 ["f32", "f16", "topk"])))
def test_predicted_bytes_exact_and_round_trip(x_enc: str, p_enc: str) -> None:
    rng = np.random.default_rng(1)
    n, C, k, pk = 37, 100, 10, 5
    P = _cpm(rng, n, C)
    x = _khot(rng, n, C, k) if x_enc == "khot" else _cpm(rng, n, C)
    msg = encode_pseudo(x, P, num_classes=C, x_enc=x_enc, p_enc=p_enc, p_k=pk)
    assert len(msg.x) + len(msg.p) == predicted_bytes(n, C, x_enc, p_enc, k, pk)
    x2, P2 = decode_pseudo(msg)
    if x_enc == "khot":
        assert np.array_equal(x2, x)
    else:
        np.testing.assert_allclose(x2, x, atol=0 if x_enc == "f32" else 1e-3)
    np.testing.assert_allclose(P2.sum(1), 1.0, atol=1e-5)
    if p_enc == "f32":
        np.testing.assert_allclose(P2, P, atol=1e-6)
    elif p_enc == "f16":
        np.testing.assert_allclose(P2, P, atol=2e-3)
    else:  # top-k: the p_k largest survive (renormalised), the rest are zero
        top = np.argsort(-P, axis=1, kind="stable")[:, :pk]
        kept = np.take_along_axis(P, top, 1)
        np.testing.assert_allclose(np.take_along_axis(P2, top, 1),
                                   kept / kept.sum(1, keepdims=True), atol=2e-3)
        assert np.all((P2 > 0).sum(1) <= pk)


def test_concrete_byte_counts() -> None:
    C = 100
    assert predicted_bytes(1, C, "khot", "f32") == 9 + 400
    assert predicted_bytes(1, C, "khot", "f16") == 9 + 200
    assert predicted_bytes(1, C, "khot", "topk", 10, 10) == 9 + 9 + 20
    assert predicted_bytes(1, C, "f16", "f16") == 400
    assert predicted_bytes(1000, C, "f32", "f32") == 800_000


@settings(max_examples=60, deadline=None)
@given(C=st.integers(2, 300), k=st.integers(1, 12), n=st.integers(0, 20), seed=st.integers(0, 999))
def test_pack_unpack_round_trip_property(C: int, k: int, n: int, seed: int) -> None:
    k = min(k, C)
    idx = _khot(np.random.default_rng(seed), n, C, k)
    data = pack_indices(idx, C)
    assert len(data) == n * khot_row_bytes(k, C)
    assert np.array_equal(unpack_indices(data, n, k, C), idx)


def test_khot_to_dense_values() -> None:
    d = khot_to_dense(np.array([[3, 0, 2]]), 5)
    np.testing.assert_allclose(d, [[1 / 2, 0, 1 / 3, 1, 0]])


def test_queries_and_cpms_round_trip() -> None:
    rng = np.random.default_rng(2)
    X = _cpm(rng, 8, 20)
    q = encode_queries(X, num_classes=20, x_enc="f32")
    assert np.array_equal(decode_queries(q), X)
    a = encode_cpms(X, num_classes=20, p_enc="topk", p_k=3)
    P = decode_cpms(a)
    assert P.shape == (8, 20) and np.all((P > 0).sum(1) == 3)


def _good(n: int = 4, C: int = 100) -> PseudoBlock:
    rng = np.random.default_rng(3)
    return encode_pseudo(_khot(rng, n, C, 10), _cpm(rng, n, C), num_classes=C, x_enc="khot",
                         p_enc="f16")


@pytest.mark.parametrize("field,value,match", [
    ("x", lambda m: m.x[:-1], "bytes"),
    ("p", lambda m: m.p + b"\0\0", "bytes"),
    ("x_enc", "png", "unknown x encoding"),
    ("p_enc", "bf16", "unknown P encoding"),
    ("C", 1, "num_classes"),
    ("C", 5000, "num_classes"),  # over the protocol's one MAX_CLASSES
    ("k", 0, "k must be"),
    ("n", -1, "out of range"),
])
def test_decode_rejects_malformed(field: str, value, match: str) -> None:
    m = _good()
    setattr(m, field, value(m) if callable(value) else value)
    with pytest.raises(ValueError, match=match):
        decode_pseudo(m)


@pytest.mark.parametrize("mutate,match", [
    (lambda d: d.pop("p_enc"), "missing required field `p_enc`"),
    (lambda d: d.update(n="4"), "Expected `int`, got `str`"),
    (lambda d: d.update(x=[1, 2]), "Expected `bytes`, got `array`"),
    (lambda d: d.update(extra=1), "unknown field `extra`"),
])
def test_block_schema_refuses_missing_and_mistyped_fields(mutate, match: str) -> None:
    d = msgspec.to_builtins(_good(), builtin_types=(bytes,))
    mutate(d)
    with pytest.raises(msgspec.ValidationError, match=match):
        msgspec.msgpack.decode(msgspec.msgpack.encode(d), type=PseudoBlock)


def test_decode_rejects_index_out_of_range_repeats_and_padding() -> None:
    C, k = 100, 10
    bad = np.arange(k)[None, :].copy()
    bad[0, 0] = 127  # fits in 7 bits but is not a class
    data = pack_indices(bad, 128)  # same 7-bit layout as C = 100
    with pytest.raises(ValueError, match="out of range"):
        unpack_indices(data, 1, k, C)
    rep = np.zeros((1, k), np.int64)
    with pytest.raises(ValueError, match="repeated"):
        unpack_indices(pack_indices(rep, C), 1, k, C)
    raw = bytearray(pack_indices(np.arange(k)[None, :], C))
    raw[-1] |= 0x01  # a padding bit (bit 72 of a 70-bit row)
    with pytest.raises(ValueError, match="padding"):
        unpack_indices(bytes(raw), 1, k, C)


def test_decode_rejects_bad_probabilities() -> None:
    C = 10
    x = np.zeros((2, C), np.float32)
    for P, match in [
        (np.full((2, C), np.nan), "NaN"),
        (np.full((2, C), np.inf), "NaN"),
        (np.tile(np.r_[-0.1, 1.1, np.zeros(C - 2)], (2, 1)), "negative"),
        (np.full((2, C), 0.5), "sum to 1"),
    ]:
        m = PseudoBlock(n=2, C=C, k=0, x_enc="f32", p_enc="f32", p_k=10, x=x.tobytes(),
                        p=P.astype("<f4").tobytes())
        with pytest.raises(ValueError, match=match):
            decode_pseudo(m)
    xb = x.copy()
    xb[0, 0] = np.inf
    m = PseudoBlock(n=2, C=C, k=0, x_enc="f32", p_enc="f32", p_k=10, x=xb.tobytes(),
                    p=np.full((2, C), 0.1, "<f4").tobytes())
    with pytest.raises(ValueError, match="x contains"):
        decode_pseudo(m)
    vals = np.array([[-1.0, 2.0]], "<f2").tobytes()
    m = PseudoBlock(n=1, C=C, k=0, x_enc="f32", p_enc="topk", p_k=2, x=x[:1].tobytes(),
                    p=pack_indices(np.array([[0, 1]]), C) + vals)
    with pytest.raises(ValueError, match="non-negative"):
        decode_pseudo(m)


def test_encode_rejects_bad_input() -> None:
    rng = np.random.default_rng(4)
    P = _cpm(rng, 3, 100)
    with pytest.raises(ValueError, match="repeated"):
        encode_pseudo(np.zeros((3, 10), np.int64), P, num_classes=100, x_enc="khot", p_enc="f16")
    with pytest.raises(ValueError, match="\\[0, 100\\)"):
        encode_pseudo(np.full((3, 1), 100), P, num_classes=100, x_enc="khot", p_enc="f16")
    with pytest.raises(ValueError, match="float16"):
        encode_pseudo(np.full((3, 100), 1e6, np.float32), P, num_classes=100, x_enc="f16",
                      p_enc="f16")
    with pytest.raises(ValueError, match="negative"):
        encode_pseudo(_khot(rng, 3, 100, 10), -P, num_classes=100, x_enc="khot", p_enc="f16")


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_corrupted_messages_decode_cleanly_or_raise_value_error(data) -> None:
    """Any byte flip / truncation / field change: a valid distribution or ValueError."""
    rng = np.random.default_rng(data.draw(st.integers(0, 10**6)))
    C = data.draw(st.sampled_from([2, 7, 64, 100]))
    x_enc = data.draw(st.sampled_from(["khot", "f16", "f32"]))
    p_enc = data.draw(st.sampled_from(["f32", "f16", "topk"]))
    k = min(10, C)
    n = data.draw(st.integers(1, 6))
    x = _khot(rng, n, C, k) if x_enc == "khot" else _cpm(rng, n, C)
    msg = encode_pseudo(x, _cpm(rng, n, C), num_classes=C, x_enc=x_enc, p_enc=p_enc, p_k=k)
    field = data.draw(st.sampled_from(["x", "p", "n", "C", "k", "p_k"]))
    if field in ("x", "p"):
        buf = bytearray(getattr(msg, field))
        if data.draw(st.booleans()) and buf:
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] ^= data.draw(st.integers(1, 255))
        else:
            del buf[data.draw(st.integers(0, len(buf))):]
        setattr(msg, field, bytes(buf))
    else:
        setattr(msg, field, data.draw(st.integers(-3, 300)))
    try:
        x2, P2 = decode_pseudo(msg)
    except ValueError:
        return
    assert np.all(np.isfinite(P2)) and np.all(P2 >= 0)
    np.testing.assert_allclose(P2.sum(axis=1), 1.0, atol=1e-4)
    assert P2.shape == (msg.n, msg.C) and x2.shape[0] == msg.n
