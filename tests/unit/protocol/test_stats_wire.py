"""Statistics wire format: exact round trips, the compact choice, predicted bytes, rejection."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from msgspec.structs import replace

from agents.learning.analytic import Statistics, StatsValidationError, one_hot
from protocol import stats as wire

DIM, CLASSES = 64, 10


def _stats(n: int, seed: int, *, soft: bool = False, dtype=np.float32, keep_raw=True):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, DIM)).astype(dtype)
    Y = (
        rng.dirichlet(np.ones(CLASSES), n)
        if soft
        else one_hot(rng.integers(0, CLASSES, n), CLASSES)
    )
    return Statistics(DIM, CLASSES, keep_raw=keep_raw).update(X, Y)


def _via_msgpack(msg: wire.StatsBody) -> wire.StatsBody:
    return msgspec.msgpack.decode(msgspec.msgpack.encode(msg), type=type(msg))


@pytest.mark.parametrize(
    ("n", "soft", "dtype", "mode"),
    [
        (5, False, np.float32, "raw"),
        (5, True, np.float64, "raw"),
        (40, True, np.float64, "dense"),  # 40 * (64 + 10) * 8 > 8 * (triangle + Q + yy)
        (3000, False, np.float32, "dense"),
        (0, False, np.float32, "raw"),
    ],
)
def test_round_trip_is_bit_exact(n, soft, dtype, mode) -> None:
    s = _stats(n, seed=n, soft=soft, dtype=dtype)
    msg = s.to_message()
    assert wire.mode_of(msg) == mode
    got = Statistics.from_message(_via_msgpack(msg))
    assert got.count == s.count and (got.dim, got.classes) == (DIM, CLASSES)
    np.testing.assert_array_equal(got.R, s.R)
    np.testing.assert_array_equal(got.Q, s.Q)
    np.testing.assert_array_equal(got.yy, s.yy)
    np.testing.assert_array_equal(got.solve(0.1), s.solve(0.1))


def test_compact_choice_and_predicted_bytes_are_exact() -> None:
    dense = wire.dense_nbytes(DIM, CLASSES)
    assert dense == 8 * (DIM * (DIM + 1) // 2 + DIM * CLASSES + CLASSES)
    # One-hot float32 samples cost 4 * DIM + 4 bytes a row: raw while n * 260 < dense.
    break_even = -(-dense // (4 * DIM + 4))
    for n in (1, break_even - 1, break_even, break_even + 5):
        s = _stats(n, seed=n)
        msg = s.to_message()
        mode, nbytes = wire.predicted_bytes(DIM, CLASSES, n, raw_dtypes=s.raw_dtypes())
        assert wire.mode_of(msg) == mode == ("raw" if n < break_even else "dense")
        assert wire.payload_nbytes(msg) == nbytes
    s = _stats(5, seed=1)
    forced = s.to_message(allow_raw=False)
    assert wire.mode_of(forced) == "dense" and wire.payload_nbytes(forced) == dense
    assert wire.predicted_bytes(DIM, CLASSES, 5) == ("dense", dense)
    assert dense < wire.naive_nbytes(DIM, CLASSES)


def test_merged_raw_statistics_stay_raw_and_exact() -> None:
    a, b = _stats(4, seed=1), _stats(6, seed=2)
    m = a + b
    assert m.is_raw and m.count == 10
    np.testing.assert_allclose(m.R, a.R + b.R, rtol=1e-13, atol=1e-13)
    got = Statistics.from_message(m.to_message())
    np.testing.assert_array_equal(got.R, m.R)


def _bad(msg: wire.StatsBody, **changes) -> wire.StatsBody:
    return replace(msg, **changes)


def test_every_kind_of_bad_message_is_rejected() -> None:
    s = _stats(3000, seed=9)
    good = s.to_message()
    tri = np.frombuffer(good.R, "<f8").copy()
    iu = np.triu_indices(DIM)
    diag_pos = np.flatnonzero(iu[0] == iu[1])
    nan_tri = tri.copy()
    nan_tri[7] = np.nan
    neg_tri = tri.copy()
    neg_tri[diag_pos[0]] = -1.0
    # Not PSD with a non-negative diagonal: add -3 * (e0 e1^T + e1 e0^T) scaled past sqrt(R00 R11).
    off = tri.copy()
    off[1] = 2.0 * np.sqrt(tri[0] * tri[diag_pos[1]])
    raw = _stats(3, seed=1).to_message()
    assert wire.mode_of(raw) == "raw"
    bad_x = np.frombuffer(raw.X, "<f4").copy()
    bad_x[0] = np.inf
    cases = [
        (_bad(good, R=nan_tri.tobytes()), "non_finite"),
        (_bad(good, R=neg_tri.tobytes()), "not_psd"),
        (_bad(good, R=off.tobytes()), "not_psd"),
        (_bad(good, R=good.R[:-8]), "shape"),
        (_bad(good, Q=good.Q + b"\0" * 8), "shape"),
        (_bad(good, dim=DIM + 1), "shape"),
        (_bad(good, count=0), "count"),
        (_bad(good, yy=np.full(CLASSES, np.nan).tobytes()), "non_finite"),
        (_bad(good, yy=good.yy[:-8]), "shape"),
        (_bad(raw, X=bad_x.tobytes()), "non_finite"),
        (_bad(raw, count=4), "shape"),
        (_bad(raw, Y=np.array([0, 1, CLASSES], "<i4").tobytes()), "shape"),
        (_bad(raw, xdtype="<f2"), "format"),
    ]
    for msg, code in cases:
        for fn in (Statistics.from_message, wire.decode_stats):  # scipy and numpy-only paths
            with pytest.raises(StatsValidationError) as e:
                fn(msg)
            assert e.value.code == code, (fn.__name__, code, str(e.value))
    # Headers out of range, missing or mistyped fields: refused when the body is decoded.
    plain = msgspec.to_builtins(good, builtin_types=(bytes,))
    for change, match in ((dict(classes=0), "\\[shape\\]"), (dict(count=-2), "\\[count\\]"),
                          (dict(dim=10**6), "\\[shape\\]"), (dict(count=1.5), "Expected `int`"),
                          (dict(Q=None), "Expected `bytes`"),
                          (dict(mode="sparse"), "unknown field")):
        data = msgspec.msgpack.encode({**plain, **change})
        with pytest.raises(msgspec.ValidationError, match=match):
            msgspec.msgpack.decode(data, type=wire.StatsDense)
    with pytest.raises(StatsValidationError) as e:  # and when built in-process
        _bad(good, classes=0)
    assert e.value.code == "shape"


def test_asymmetric_dense_sums_are_rejected() -> None:
    # The triangle wire mode is symmetric by construction; a full R given in-process is checked.
    s = _stats(3000, seed=10)
    R = s.R
    R[2, 5] *= 1.01
    with pytest.raises(StatsValidationError) as e:
        wire.validate_sums(R, s.Q, s.count, s.yy)
    assert e.value.code == "asymmetric"


def test_protocol_stats_imports_neither_zenoh_nor_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys, msgspec, protocol.stats as s; "
        "b = msgspec.msgpack.decode(sys.stdin.buffer.read(), type=s.StatsDense); "
        "m = s.decode_stats(b); "
        "assert m.count == 5; "
        "assert not {'torch', 'zenoh', 'scipy', 'agents'} & set(sys.modules), sys.modules.keys()"
    )
    msg = msgspec.msgpack.encode(_stats(5, seed=1).to_message(allow_raw=False))
    r = subprocess.run([sys.executable, "-c", code], input=msg, capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()
