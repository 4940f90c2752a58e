"""The replay judge at the edge of every tolerance, and every envelope field judged exactly."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import msgpack
import numpy as np
import pytest

from protocol import chunks, envelope, live, pseudo
from protocol.ccl import CpmQuery, CpmReply, PseudoReply, PseudoWire
from protocol.dsi import DsiEvalReport, ModelReply
from protocol.messages import Body, stage_report
from protocol.stats import StatsDense, StatsRaw
from recordings.mcap_io import Recorded
from recordings.replay import DIVERGED, EQUIVALENT, IDENTICAL, _plain, compare, load
from tests.helpers.paths import ROOT

# The tolerances as documented (docs/recordings.md "Verdicts", protocol/tolerance.py), written
# out here on purpose: a test reading them from protocol.tolerance would follow a loosened one.
F16 = 2.0**-8
F32 = 1e-5
STATS = 1e-5  # stats.dense R, Q, yy; stats.dense.chunk data
W = 1e-4  # model.reply W
ACCURACY = 0.01  # absolute
POSE = 1e-6  # absolute (living-fleet poses)

TOPIC = "fleet/r/student0/program"
BASE = np.array([1.0, 0.25, 0.5, 0.125])  # block scale max|a| = 1: deviation = |a1 - b1|
C = 4
IDX = pseudo.pack_indices(np.array([[0, 1], [2, 3]]), C)  # topk: 2 rows x p_k=2 indices


def _message(body: Body, **env: object) -> Recorded:
    head = dict(run="r", src="teacher1", dst="student0", seq=3, stage=1, t=10)
    head.update(env)
    return Recorded(TOPIC, 10, 10, int(head["seq"]), envelope.encode(body, **head))


def _block(dtype: str, values: np.ndarray, prefix: bytes = b"") -> bytes:
    return prefix + np.asarray(values, dtype).tobytes()


def _pblock(p: bytes, enc: str) -> pseudo.PseudoBlock:
    return pseudo.PseudoBlock(n=2 if enc == "topk" else 1, C=C, k=2, x_enc="khot", p_enc=enc,
                              p_k=2, x=b"\x1b", p=p)


def _xblock(x: bytes, enc: str) -> pseudo.PseudoBlock:
    return pseudo.PseudoBlock(n=1, C=C, k=0, x_enc=enc, p_enc="f16", p_k=2, x=x,
                              p=_block("<f2", BASE))


def _pseudo(khot: pseudo.PseudoBlock, dense: pseudo.PseudoBlock) -> PseudoReply:
    return PseudoReply(classes=[0, 1], pseudo=PseudoWire(C=C, khot=khot, dense=dense,
                                                         khot_counts=[1, 0],
                                                         dense_counts=[1, 0]),
                       shortfall={}, queries=5)


def _empty(enc: str = "f16") -> pseudo.PseudoBlock:
    return pseudo.PseudoBlock(n=0, C=C, k=0, x_enc="f16", p_enc=enc, p_k=2, x=b"", p=b"")


def _stats_dense(field: str, data: bytes) -> StatsDense:
    parts = {"R": _block("<f8", BASE), "Q": _block("<f8", BASE), "yy": _block("<f8", BASE)}
    parts[field] = data
    return StatsDense(seq=0, dim=2, classes=2, count=7, **parts)


def _stats_raw(field: str, data: bytes, dtype: str) -> StatsRaw:
    parts = {"X": _block(dtype, BASE), "Y": _block(dtype, BASE)}
    parts[field] = data
    return StatsRaw(seq=0, dim=2, classes=2, count=2, xdtype=dtype, ydtype=dtype, **parts)


def _dense_chunk(data: bytes, crc: str = "0000abcd", digest: str = "ab" * 16) -> Body:
    return chunks.DenseChunk(msg=0, index=0, total=1, dim=2, classes=2, count=7, digest=digest,
                             crc=crc, offset=0, data=data)


def _raw_chunk(field: str, data: bytes, crc: str = "0000abcd",
               digest: str = "ab" * 16) -> Body:
    parts = {"X": _block("<f4", BASE), "Y": _block("<f4", BASE)}
    parts[field] = data
    return chunks.RawChunk(msg=0, index=0, total=1, dim=2, classes=2, count=2, digest=digest,
                           crc=crc, xdtype="<f4", ydtype="<f4", row=0, **parts)


def _model(data: bytes, lam: float = 1.0) -> ModelReply:
    return ModelReply(dim=2, classes=2, count=9, messages=1, lam=lam, W=data)


@dataclass(frozen=True)
class Block:
    """A float block of one kind: how to build the body around its bytes, and its tolerance."""

    name: str
    body: Callable[[bytes], Body]
    dtype: str
    rtol: float
    prefix: bytes = b""


BLOCKS = [
    Block("pseudo.khot.p f16", lambda b: _pseudo(_pblock(b, "f16"), _empty()), "<f2", F16),
    Block("pseudo.khot.p f32", lambda b: _pseudo(_pblock(b, "f32"), _empty()), "<f4", F32),
    Block("pseudo.khot.p topk", lambda b: _pseudo(_pblock(b, "topk"), _empty()), "<f2", F16,
          IDX),
    Block("pseudo.dense.x f16", lambda b: _pseudo(_empty(), _xblock(b, "f16")), "<f2", F16),
    Block("pseudo.dense.x f32", lambda b: _pseudo(_empty(), _xblock(b, "f32")), "<f4", F32),
    Block("pseudo.dense.p f16", lambda b: _pseudo(_empty(), pseudo.PseudoBlock(
        n=1, C=C, k=0, x_enc="f16", p_enc="f16", p_k=2, x=_block("<f2", BASE), p=b)),
        "<f2", F16),
    Block("pseudo.dense.p f32", lambda b: _pseudo(_empty(), pseudo.PseudoBlock(
        n=1, C=C, k=0, x_enc="f16", p_enc="f32", p_k=2, x=_block("<f2", BASE), p=b)),
        "<f4", F32),
    Block("cpms.p f16", lambda b: CpmReply(classes=[0, 1], cpms=pseudo.CpmBlock(
        n=1, C=C, p_enc="f16", p_k=2, p=b)), "<f2", F16),
    Block("cpms.p f32", lambda b: CpmReply(classes=[0, 1], cpms=pseudo.CpmBlock(
        n=1, C=C, p_enc="f32", p_k=2, p=b)), "<f4", F32),
    Block("cpms.p topk", lambda b: CpmReply(classes=[0, 1], cpms=pseudo.CpmBlock(
        n=2, C=C, p_enc="topk", p_k=2, p=b)), "<f2", F16, IDX),
    Block("queries.x f16", lambda b: CpmQuery(queries=pseudo.QueryBlock(
        n=1, C=C, k=0, x_enc="f16", x=b), p_enc="f16", p_k=2), "<f2", F16),
    Block("queries.x f32", lambda b: CpmQuery(queries=pseudo.QueryBlock(
        n=1, C=C, k=0, x_enc="f32", x=b), p_enc="f16", p_k=2), "<f4", F32),
    *[Block(f"stats.dense {f}", lambda b, f=f: _stats_dense(f, b), "<f8", STATS)
      for f in ("R", "Q", "yy")],
    *[Block(f"stats.raw {f} {dt}", lambda b, f=f, dt=dt: _stats_raw(f, b, dt), dt, F32)
      for f in ("X", "Y") for dt in ("<f4", "<f8")],
    Block("stats.dense.chunk data", _dense_chunk, "<f8", STATS),
    *[Block(f"stats.raw.chunk {f}", lambda b, f=f: _raw_chunk(f, b), "<f4", F32)
      for f in ("X", "Y")],
    Block("model.reply W", _model, "<f8", W),
]


def _verdict(a: Body, b: Body, *, exact: bool = False) -> str:
    return compare([_message(a)], [_message(b, t=99)], exact=exact).verdict


def _nudged(block: Block, factor: float) -> tuple[bytes, float]:
    """BASE with value 1 moved by factor x rtol (x the block scale 1); the deviation it has."""
    b = BASE.copy()
    b[1] += factor * block.rtol
    rounded = np.asarray(b, block.dtype).astype(np.float64)
    return _block(block.dtype, b, block.prefix), float(abs(rounded[1] - BASE[1]))


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.name)
def test_float_blocks_at_the_edge_of_their_tolerance(block: Block) -> None:
    base = block.body(_block(block.dtype, BASE, block.prefix))
    assert _verdict(base, base) == IDENTICAL
    # float16 steps near 0.25 are 2^-12 = rtol/16: "just" is one step; wider types 1 %.
    step = 1 / 16 if block.dtype == "<f2" else 0.01
    inside, dev_in = _nudged(block, 1 - step)
    outside, dev_out = _nudged(block, 1 + step)
    assert dev_in < block.rtol < dev_out  # the bytes really sit on either side of the edge
    assert dev_out < (1 + 2 * step) * block.rtol
    v = compare([_message(base)], [_message(block.body(inside))])
    assert v.verdict == EQUIVALENT, v.summary()
    (dev,) = v.deviations
    assert dev.largest == pytest.approx(dev_in) and dev.tolerance == block.rtol
    v = compare([_message(base)], [_message(block.body(outside))])
    assert v.verdict == DIVERGED and v.divergence.reason == "numeric", v.summary()
    assert "(value 1)" in v.divergence.field
    assert _verdict(base, block.body(inside), exact=True) == DIVERGED  # --exact: bytes


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.dtype == "<f2"], ids=lambda b: b.name)
def test_float16_blocks_pass_exactly_at_their_tolerance(block: Block) -> None:
    base = block.body(_block(block.dtype, BASE, block.prefix))
    at, dev = _nudged(block, 1.0)
    assert dev == block.rtol  # representable: max|a - b| = rtol * scale, which is "<="
    assert _verdict(base, block.body(at)) == EQUIVALENT


@pytest.mark.parametrize("block", [b for b in BLOCKS if b.prefix], ids=lambda b: b.name)
def test_topk_indices_before_the_values_are_exact(block: Block) -> None:
    base = block.body(_block(block.dtype, BASE, block.prefix))
    other = bytes([block.prefix[0] ^ 0x40]) + block.prefix[1:]
    v = compare([_message(base)], [_message(block.body(_block(block.dtype, BASE, other)))])
    assert v.verdict == DIVERGED and v.divergence.reason == "structural"
    assert "(indices)" in v.divergence.field


def _report(**f: float) -> Body:
    return stage_report(1, "teacher1", f.get("accuracy", 0.5), f.get("macro_accuracy", 0.5),
                        [0, 1], retention=f.get("retention", 0.5), pseudo_samples=20)


def _eval(accuracy: float = 0.5, digest: str = "ab" * 16) -> Body:
    return DsiEvalReport(count=9, messages=1, test_samples=10, correct=5, accuracy=accuracy,
                         class_correct={0: 5}, class_total={0: 10}, w_digest=digest,
                         fetched_bytes=100)


def _pose(**f: float) -> Body:
    v = {"x": 100.0, "y": -50.0, "heading": 1.5, "vx": 2.0, "vy": -1.0, **f}
    return live.PoseReport(t=4, classes=[0, 1], hops=[0, 2], num_classes=C, **v)


def _status(**f: float) -> Body:
    v = {"accuracy": 0.5, "macro_accuracy": 0.5, **f}
    return live.StatusReport(t=4, classes=[0, 1], num_classes=C, kt_bytes=10, sent_bytes=20,
                             exchanges=[], encounters=[], next_cell="0_0", **v)


SCALARS = [
    *[(f"stage_report {f}", lambda v, f=f: _report(**{f: v}), 0.5, ACCURACY)
      for f in ("accuracy", "macro_accuracy", "retention")],
    ("dsi_eval_report accuracy", lambda v: _eval(accuracy=v), 0.5, ACCURACY),
    *[(f"status.report {f}", lambda v, f=f: _status(**{f: v}), 0.5, ACCURACY)
      for f in ("accuracy", "macro_accuracy")],
    *[(f"pose.report {f}", lambda v, f=f: _pose(**{f: v}), getattr(_pose(), f), POSE)
      for f in ("x", "y", "heading", "vx", "vy")],
]


@pytest.mark.parametrize(("make", "value", "atol"), [s[1:] for s in SCALARS],
                         ids=[s[0] for s in SCALARS])
def test_float_scalars_at_the_edge_of_their_tolerance(make, value: float, atol: float) -> None:
    base = make(value)
    assert _verdict(base, base) == IDENTICAL
    for sign in (1, -1):
        v = compare([_message(base)], [_message(make(value + sign * 0.99 * atol))])
        assert v.verdict == EQUIVALENT, v.summary()
        assert v.deviations[0].tolerance == atol
        v = compare([_message(base)], [_message(make(value + sign * 1.01 * atol))])
        assert v.verdict == DIVERGED and v.divergence.reason == "numeric", v.summary()


DIGESTS = [  # (name, body from a digest, hex digits the field holds)
    ("dsi_eval_report w_digest", lambda d: _eval(digest=d), 32),
    ("stats.dense.chunk crc", lambda d: _dense_chunk(_block("<f8", BASE), crc=d), 8),
    ("stats.dense.chunk digest", lambda d: _dense_chunk(_block("<f8", BASE), digest=d), 32),
    ("stats.raw.chunk crc", lambda d: _raw_chunk("X", _block("<f4", BASE), crc=d), 8),
    ("stats.raw.chunk digest", lambda d: _raw_chunk("X", _block("<f4", BASE), digest=d), 32),
]


@pytest.mark.parametrize(("make", "width"), [d[1:] for d in DIGESTS], ids=[d[0] for d in DIGESTS])
def test_digests_are_judged_by_the_partition_they_induce(make, width: int) -> None:
    def run(*digests: str) -> list[Recorded]:
        return [_message(make(d * (width // 2)), src=f"dsi{i}", seq=i)
                for i, d in enumerate(digests)]

    assert compare(run("aa", "aa", "cc"), run("aa", "aa", "cc")).verdict == IDENTICAL
    assert compare(run("aa", "aa", "cc"), run("bb", "bb", "dd")).verdict == EQUIVALENT
    v = compare(run("aa", "aa", "cc"), run("bb", "dd", "dd"))
    assert v.verdict == DIVERGED and v.divergence.reason == "structural"
    assert compare(run("aa", "cc"), run("bb", "bb")).verdict == DIVERGED


def test_floats_without_a_tolerance_and_every_discrete_field_are_exact() -> None:
    w = _block("<f8", BASE)
    assert _verdict(_model(w, lam=1.0), _model(w, lam=1.0 + 1e-15)) == DIVERGED  # lam: exact
    assert _verdict(_report(), stage_report(1, "teacher1", 0.5, 0.5, [0, 1], retention=0.5,
                                            pseudo_samples=21)) == DIVERGED
    assert _verdict(_report(), stage_report(1, "teacher1", 0.5, 0.5, [0, 2], retention=0.5,
                                            pseudo_samples=20)) == DIVERGED
    assert _verdict(_pose(), live.PoseReport(t=5, x=100.0, y=-50.0, heading=1.5, vx=2.0, vy=-1.0,
                                             classes=[0, 1], hops=[0, 2],
                                             num_classes=C)) == DIVERGED
    def cpms(p: bytes) -> Body:
        return CpmReply(classes=[0, 1], cpms=pseudo.CpmBlock(n=1, C=C, p_enc="f16", p_k=2, p=p))

    # A shape change is never within tolerance, however close the values.
    v = compare([_message(cpms(_block("<f2", BASE)))], [_message(cpms(_block("<f2", BASE[:3])))])
    assert v.verdict == DIVERGED and v.divergence.reason == "structural"


# --------------------------------------------------------------------- envelope fields

CHANGED = {"v": lambda x: x + 1, "kind": lambda x: "ack" if x != "ack" else "error",
           "run": lambda x: x + "x", "src": lambda x: x + "x", "dst": lambda x: x + "x",
           "seq": lambda x: x + 1, "stage": lambda x: x + 1}
FIELDS = ("v", "kind", "run", "src", "dst", "seq", "stage", "t", "body")


def _with(r: Recorded, name: str, value: object) -> Recorded:
    e = _plain(r)
    e[FIELDS.index(name)] = value
    return Recorded(r.topic, r.log_time, r.publish_time, r.sequence,
                    msgpack.packb(e, use_bin_type=True))


def _golden() -> list[Recorded]:
    return [m for name in ("ccl_small", "dsi_small")
            for m in load(ROOT / "recordings" / "golden" / f"{name}.mcap").messages]


@pytest.fixture(scope="module")
def golden() -> list[Recorded]:
    return _golden()


def test_envelope_has_the_fields_this_test_changes() -> None:
    assert tuple(envelope.Envelope.__struct_fields__) == FIELDS
    assert set(CHANGED) == set(FIELDS) - {"t", "body"}


@pytest.mark.parametrize("name", list(CHANGED))
def test_each_envelope_field_alone_diverges_built_message(name: str) -> None:
    r = _message(_model(_block("<f8", BASE)))
    changed = _with(r, name, CHANGED[name](_plain(r)[FIELDS.index(name)]))
    v = compare([r], [changed])
    assert v.verdict == DIVERGED and v.divergence.reason == "structural", v.summary()
    if name in ("src", "seq"):  # the pairing key: the recorded message was not sent again
        assert v.divergence.field == "(message)" and v.divergence.replayed == "<not sent>"
    else:
        assert v.divergence.field == name
    assert compare([r], [changed], exact=True).verdict == DIVERGED


@pytest.mark.parametrize("name", list(CHANGED))
def test_each_envelope_field_alone_diverges_every_golden_message(golden, name: str) -> None:
    i = FIELDS.index(name)
    for r in golden:
        v = compare([r], [_with(r, name, CHANGED[name](_plain(r)[i]))])
        assert v.verdict == DIVERGED, (name, r.topic, v.summary())
        if name not in ("src", "seq"):
            assert v.divergence.field == name


def test_the_send_time_alone_is_exempt(golden) -> None:
    moved = [_with(r, "t", _plain(r)[7] + 123_456_789) for r in golden]
    assert compare(golden, moved).verdict == IDENTICAL
    assert compare(golden, moved, exact=True).verdict == IDENTICAL
    r = _message(_model(_block("<f8", BASE)))
    assert compare([r], [_with(r, "t", 0)]).verdict == IDENTICAL
