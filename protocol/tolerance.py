"""How two runs' messages may differ and still be equivalent: which fields carry float numbers.

A replay on another CPU (another BLAS kernel, another vector width) rounds differently, so the
float numbers a robot computes may differ in their last bits while everything discrete — kinds,
keys, senders, receivers, sequence numbers, shapes, k-hot indices, labels, counts — stays the
same. This module names, per message kind, the fields that hold floats and the tolerance each
gets; every other field must match exactly. It is part of the protocol because it describes
what the bytes mean (docs/recordings.md states the guarantees).

A tolerance is scale-relative: a float block is equivalent when

    max |a - b|  <=  rtol * max(max |a|, floor)

over the block (a = recorded, b = replayed), so probabilities, sums of squares and weights are
judged on their own scale. Digests of float data (`w_digest`) cannot be compared bit for bit
across machines; they are equivalent when they partition the messages the same way (every robot
that held the same W in the recording holds the same W in the replay).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from protocol import pseudo


@dataclass(frozen=True)
class FloatBlock:
    """Bytes holding little-endian floats of `dtype` after `prefix` bytes of discrete data."""

    dtype: str  # numpy dtype string: "<f2", "<f4", "<f8"
    rtol: float
    prefix: int = 0  # leading bytes that are exact (packed top-k indices)


@dataclass(frozen=True)
class FloatScalar:
    """A float value (an accuracy): equivalent within `atol`."""

    atol: float


@dataclass(frozen=True)
class Digest:
    """A hash of float data: compared by the partition it induces, not by value."""


Rule = FloatBlock | FloatScalar | Digest

# Relative tolerance per float width. float16 rows (CPMs, dense x): 4 ulps of the block's
# largest value; float32: ~80 ulps.
RTOL = {"<f2": 2.0**-8, "<f4": 1e-5, "<f8": 1e-5}
# R, Q, yy are float64 sums, but of the world's float32 features, whose last bits depend on
# the BLAS kernel that computed them: they agree to float32 precision, not float64 (measured:
# 9e-8 of the block scale between an AVX2 and an AVX-512 machine).
STATS_RTOL = 1e-5
# W = (R + lam I)^-1 Q is a linear solve: the statistics' rounding is amplified by the
# condition number of R + lam I.
W_RTOL = 1e-4
# Accuracies are fractions of test frames; one flipped prediction in a few hundred frames.
ACCURACY_ATOL = 0.01
# Living-fleet poses are the world's float64 trajectories (m, rad, m/s): last-bit differences
# of the smoothing on another CPU, far below a metre.
POSE_ATOL = 1e-6

_DTYPE = {"f16": "<f2", "f32": "<f4"}


def _p_rule(block: dict[str, Any]) -> FloatBlock | None:
    """The P bytes of a pseudo/CPM block: dense f16/f32, or packed indices then f16 values."""
    enc = block.get("p_enc")
    if enc in _DTYPE:
        return FloatBlock(_DTYPE[enc], RTOL[_DTYPE[enc]])
    if enc == "topk":
        try:
            prefix = int(block["n"]) * pseudo.khot_row_bytes(int(block["p_k"]), int(block["C"]))
        except (KeyError, TypeError, ValueError):
            return None
        return FloatBlock("<f2", RTOL["<f2"], prefix)
    return None


def _x_rule(block: dict[str, Any]) -> FloatBlock | None:
    enc = block.get("x_enc")
    return FloatBlock(_DTYPE[enc], RTOL[_DTYPE[enc]]) if enc in _DTYPE else None


def _blocks(prefix: str, block: Any, *, x: bool, p: bool) -> dict[str, Rule]:
    if not isinstance(block, dict):
        return {}
    out: dict[str, Rule] = {}
    if x and (rule := _x_rule(block)) is not None:
        out[f"{prefix}.x"] = rule
    if p and (rule := _p_rule(block)) is not None:
        out[f"{prefix}.p"] = rule
    return out


def float_fields(kind: str, body: Any) -> dict[str, Rule]:
    """Field paths (dotted, from the body) of `kind` that hold floats, with their rules.

    `body` is the recorded body as plain msgpack data; paths absent from the result are exact.
    """
    if not isinstance(body, dict):
        return {}
    if kind == "program.pseudo":
        pw = body.get("pseudo")
        if not isinstance(pw, dict):
            return {}
        return {**_blocks("pseudo.khot", pw.get("khot"), x=False, p=True),
                **_blocks("pseudo.dense", pw.get("dense"), x=True, p=True)}
    if kind == "cpm.reply":
        return _blocks("cpms", body.get("cpms"), x=False, p=True)
    if kind == "cpm.query":
        return _blocks("queries", body.get("queries"), x=True, p=False)
    if kind == "control.stage_report":
        return {"accuracy": FloatScalar(ACCURACY_ATOL),
                "macro_accuracy": FloatScalar(ACCURACY_ATOL),
                "retention": FloatScalar(ACCURACY_ATOL)}
    if kind == "stats.dense":
        return {name: FloatBlock("<f8", STATS_RTOL) for name in ("R", "Q", "yy")}
    if kind == "stats.raw":
        out: dict[str, Rule] = {}
        for name, dt in (("X", body.get("xdtype")), ("Y", body.get("ydtype"))):
            if dt in RTOL:
                out[name] = FloatBlock(dt, RTOL[dt])
        return out
    if kind == "stats.dense.chunk":  # a range of the float64 words R-triangle | Q | yy
        return {"data": FloatBlock("<f8", STATS_RTOL), "crc": Digest(), "digest": Digest()}
    if kind == "stats.raw.chunk":
        out = {"crc": Digest(), "digest": Digest()}  # type: dict[str, Rule]
        for name, dt in (("X", body.get("xdtype")), ("Y", body.get("ydtype"))):
            if dt in RTOL:
                out[name] = FloatBlock(dt, RTOL[dt])
        return out
    if kind == "model.reply":
        return {"W": FloatBlock("<f8", W_RTOL)}
    if kind == "control.dsi_eval_report":
        return {"accuracy": FloatScalar(ACCURACY_ATOL), "w_digest": Digest()}
    if kind == "pose.report":  # the world's trajectory (float64 smoothing of the GPS track)
        return {name: FloatScalar(POSE_ATOL) for name in ("x", "y", "heading", "vx", "vy")}
    if kind == "status.report":
        return {"accuracy": FloatScalar(ACCURACY_ATOL),
                "macro_accuracy": FloatScalar(ACCURACY_ATOL)}
    return {}
