"""Wire encodings of CCL pseudo-samples (x, P(y|x)): packed k-hot ranks, float16/32, top-k CPMs.

Pure numpy. The encoders return the typed blocks that travel inside message bodies
(`PseudoBlock`, `QueryBlock`, `CpmBlock`) and the decoders take them. Every layout has a byte
count known in advance (`predicted_bytes`), and decoding rejects anything malformed with
ValueError. Layouts (all per sample, rows concatenated):

x encodings
  "khot" : the sparse k-hot reciprocal-rank feature (paper Sec. V-A (7), k = 10). Only the
           class indices of ranks 1..k are sent, in rank order, each as b = ceil(log2 C) bits,
           most significant bit first; the row is zero-padded to a whole byte. The RR values
           1/rank are implied by position. Row = ceil(k*b/8) bytes (C=100, k=10: 70 bits -> 9 B).
  "f16"  : C little-endian IEEE float16 values (2C bytes).
  "f32"  : C little-endian float32 values (4C bytes).
P encodings
  "f32"  : C float32 (4C bytes); "f16": C float16 (2C bytes). Rows must sum to 1 (tolerance
           below); the decoder renormalises.
  "topk" : the p_k largest probabilities: ceil(p_k*b/8) bytes of packed class indices (as for
           "khot", distinct, in any order) followed by p_k float16 values (2*p_k bytes). The
           decoder scatters them into a dense row and renormalises to sum 1: the mass outside
           the top p_k is dropped (documented loss).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocol.messages import MAX_CLASSES, Body

X_ENCODINGS = ("khot", "f16", "f32")
P_ENCODINGS = ("f32", "f16", "topk")
MAX_SAMPLES = 1 << 22
F16_MAX = 65504.0
# Row-sum tolerance of dense CPMs before renormalisation; float16 rounding of 100 values that
# sum to 1 moves the sum by < 5e-4, so 1e-2 only rejects rows that are not distributions.
ROW_SUM_TOL = {"f32": 1e-3, "f16": 1e-2}


class PseudoBlock(Body):
    """n pseudo-samples: x rows then P rows (`encode_pseudo`; k = 0 for dense x)."""

    n: int
    C: int
    k: int
    x_enc: str
    p_enc: str
    p_k: int
    x: bytes
    p: bytes


class QueryBlock(Body):
    """n explicit queries x (`encode_queries`); k = ranks per k-hot row, 0 for dense rows."""

    n: int
    C: int
    k: int
    x_enc: str
    x: bytes


class CpmBlock(Body):
    """n class probability maps (`encode_cpms`)."""

    n: int
    C: int
    p_enc: str
    p_k: int
    p: bytes


def index_bits(num_classes: int) -> int:
    """Bits per class index: ceil(log2 C) (7 for C = 100), at least 1."""
    _check_C(num_classes)
    return max(1, math.ceil(math.log2(num_classes)))


def khot_row_bytes(k: int, num_classes: int) -> int:
    """Bytes of one packed row of k class indices."""
    return math.ceil(k * index_bits(num_classes) / 8)


def x_row_bytes(x_enc: str, num_classes: int, k: int) -> int:
    if x_enc == "khot":
        return khot_row_bytes(k, num_classes)
    if x_enc in ("f16", "f32"):
        return num_classes * (2 if x_enc == "f16" else 4)
    raise ValueError(f"unknown x encoding {x_enc!r}; expected one of {X_ENCODINGS}")


def p_row_bytes(p_enc: str, num_classes: int, p_k: int) -> int:
    if p_enc == "topk":
        return khot_row_bytes(p_k, num_classes) + 2 * p_k
    if p_enc in ("f16", "f32"):
        return num_classes * (2 if p_enc == "f16" else 4)
    raise ValueError(f"unknown P encoding {p_enc!r}; expected one of {P_ENCODINGS}")


def predicted_bytes(
    n: int, num_classes: int, x_enc: str, p_enc: str, k: int = 10, p_k: int = 10
) -> int:
    """Exact size of the "x" plus "p" byte strings that `encode_pseudo` produces for n samples."""
    _check_C(num_classes)
    _check_k(k, num_classes, "k")
    _check_k(p_k, num_classes, "p_k")
    if not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    return int(n) * (x_row_bytes(x_enc, num_classes, k) + p_row_bytes(p_enc, num_classes, p_k))


# ---------------------------------------------------------------- k-hot index packing


def pack_indices(idx: np.ndarray, num_classes: int) -> bytes:
    """Pack int indices [n, k] (each in [0, C)) MSB-first, b bits each, byte-padded per row."""
    idx = np.asarray(idx)
    if idx.ndim != 2 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"indices must be a 2-D int array, got {idx.shape} {idx.dtype}")
    if idx.size and (idx.min() < 0 or idx.max() >= num_classes):
        raise ValueError(f"indices must lie in [0, {num_classes})")
    n, k = idx.shape
    b = index_bits(num_classes)
    shifts = np.arange(b - 1, -1, -1, dtype=np.int64)
    bits = ((idx.astype(np.int64)[:, :, None] >> shifts) & 1).astype(np.uint8).reshape(n, k * b)
    pad = khot_row_bytes(k, num_classes) * 8 - k * b
    bits = np.concatenate([bits, np.zeros((n, pad), np.uint8)], axis=1)
    return np.packbits(bits, axis=1).tobytes()


def unpack_indices(
    data: bytes, n: int, k: int, num_classes: int, *, distinct: bool = True
) -> np.ndarray:
    """Inverse of `pack_indices`; validates length, zero padding, range and distinct rows."""
    row = khot_row_bytes(k, num_classes)
    if len(data) != n * row:
        raise ValueError(f"index block has {len(data)} bytes, expected {n} x {row} = {n * row}")
    b = index_bits(num_classes)
    raw = np.frombuffer(data, dtype=np.uint8).reshape(n, row)
    bits = np.unpackbits(raw, axis=1)
    if np.any(bits[:, k * b :]):
        raise ValueError("non-zero padding bits in packed indices")
    weights = (1 << np.arange(b - 1, -1, -1, dtype=np.int64))
    idx = (bits[:, : k * b].reshape(n, k, b).astype(np.int64) * weights).sum(axis=2)
    if idx.size and idx.max() >= num_classes:
        raise ValueError(f"packed index {int(idx.max())} out of range [0, {num_classes})")
    if distinct and k > 1 and n:
        s = np.sort(idx, axis=1)
        if np.any(s[:, 1:] == s[:, :-1]):
            raise ValueError("repeated class index within one k-hot row")
    return idx


def khot_to_dense(idx: np.ndarray, num_classes: int) -> np.ndarray:
    """k-hot RR indices [n, k] (rank order) -> dense RR feature [n, C]: 1/rank, zeros elsewhere."""
    idx = np.asarray(idx)
    if idx.ndim != 2:
        raise ValueError(f"indices must be 2-D, got shape {idx.shape}")
    n, k = idx.shape
    out = np.zeros((n, num_classes), dtype=np.float32)
    rr = (1.0 / np.arange(1, k + 1)).astype(np.float32)
    out[np.arange(n)[:, None], idx] = rr[None, :]
    return out


# ---------------------------------------------------------------- encode / decode


def _encode_x(x: np.ndarray, C: int, x_enc: str) -> tuple[bytes, int]:
    """-> (bytes, k); k = 0 for dense encodings."""
    if x_enc == "khot":
        k = x.shape[1]
        _check_k(k, C, "k")
        if x.shape[0] and k > 1:
            srt = np.sort(x, axis=1)
            if np.any(srt[:, 1:] == srt[:, :-1]):
                raise ValueError("repeated class index within one k-hot row")
        return pack_indices(x, C), int(k)
    if x_enc in ("f16", "f32"):
        if x.shape[1] != C:
            raise ValueError(f"dense x must have {C} columns, got {x.shape[1]}")
        if not np.all(np.isfinite(x)):
            raise ValueError("x contains NaN or Inf")
        if x_enc == "f16" and x.size and float(np.max(np.abs(x))) > F16_MAX:
            raise ValueError("x overflows float16")
        return np.ascontiguousarray(x, dtype="<f2" if x_enc == "f16" else "<f4").tobytes(), 0
    raise ValueError(f"unknown x encoding {x_enc!r}; expected one of {X_ENCODINGS}")


def _encode_p(P: np.ndarray, C: int, p_enc: str, p_k: int) -> bytes:
    if P.ndim != 2 or P.shape[1] != C:
        raise ValueError(f"P must have shape [n, {C}], got {P.shape}")
    _check_probs(P.astype(np.float64), "f32")
    if p_enc == "topk":
        _check_k(p_k, C, "p_k")
        top = np.argsort(-P, axis=1, kind="stable")[:, :p_k]
        vals = np.take_along_axis(P, top, axis=1)
        return pack_indices(top, C) + np.ascontiguousarray(vals, dtype="<f2").tobytes()
    if p_enc in ("f16", "f32"):
        return np.ascontiguousarray(P, dtype="<f2" if p_enc == "f16" else "<f4").tobytes()
    raise ValueError(f"unknown P encoding {p_enc!r}; expected one of {P_ENCODINGS}")


def encode_pseudo(
    x: np.ndarray,
    P: np.ndarray,
    *,
    num_classes: int,
    x_enc: str,
    p_enc: str,
    p_k: int = 10,
) -> PseudoBlock:
    """Encode pseudo-samples. x: int [n, k] rank indices for "khot", float [n, C] otherwise.

    len(block.x) + len(block.p) == predicted_bytes(n, C, x_enc, p_enc, k, p_k) (block.k = 0
    for dense x).
    """
    C = _check_C(num_classes)
    x, P = np.asarray(x), np.asarray(P)
    if x.ndim != 2 or P.ndim != 2 or x.shape[0] != P.shape[0]:
        raise ValueError(f"x and P must be 2-D with equal rows, got {x.shape}, {P.shape}")
    xb, k = _encode_x(x, C, x_enc)
    pb = _encode_p(P, C, p_enc, p_k)
    return PseudoBlock(n=int(P.shape[0]), C=C, k=k, x_enc=x_enc, p_enc=p_enc, p_k=int(p_k),
                       x=xb, p=pb)


def encode_queries(x: np.ndarray, *, num_classes: int, x_enc: str) -> QueryBlock:
    """Explicit queries (the Prior strategy)."""
    C = _check_C(num_classes)
    x = np.asarray(x)
    if x.ndim != 2:
        raise ValueError(f"x must be 2-D, got {x.shape}")
    xb, k = _encode_x(x, C, x_enc)
    return QueryBlock(n=int(x.shape[0]), C=C, k=k, x_enc=x_enc, x=xb)


def encode_cpms(P: np.ndarray, *, num_classes: int, p_enc: str, p_k: int = 10) -> CpmBlock:
    """Plain answers to explicit queries."""
    C = _check_C(num_classes)
    P = np.asarray(P)
    pb = _encode_p(P, C, p_enc, p_k)  # refuses anything but [n, C] first
    return CpmBlock(n=int(P.shape[0]), C=C, p_enc=p_enc, p_k=int(p_k), p=pb)


def _check_block(block: PseudoBlock | QueryBlock | CpmBlock, cls: type) -> None:
    """The block's kind and header ranges; the byte strings are checked by the decoders."""
    if not isinstance(block, cls):
        raise ValueError(f"expected a {cls.__name__}, got {type(block).__name__}")
    _check_C(block.C)
    if isinstance(block.n, bool) or not isinstance(block.n, int) or not 0 <= block.n <= MAX_SAMPLES:
        raise ValueError(f"n = {block.n!r} out of range [0, {MAX_SAMPLES}]")


def _decode_x(data: bytes, n: int, C: int, k: int, x_enc: str) -> np.ndarray:
    if x_enc == "khot":
        _check_k(k, C, "k")
        return unpack_indices(data, n, k, C)
    if x_enc in ("f16", "f32"):
        if k != 0:  # a dense row is C floats; there are no ranks to keep
            raise ValueError(f"k must be 0 for dense x rows ({x_enc}), got {k!r}")
        dt = "<f2" if x_enc == "f16" else "<f4"
        need = n * C * np.dtype(dt).itemsize
        if len(data) != need:
            raise ValueError(f"x block has {len(data)} bytes, expected {need}")
        x = np.frombuffer(data, dtype=dt).reshape(n, C).astype(np.float32)
        if not np.all(np.isfinite(x)):
            raise ValueError("x contains NaN or Inf")
        return x
    raise ValueError(f"unknown x encoding {x_enc!r}; expected one of {X_ENCODINGS}")


def _decode_p(data: bytes, n: int, C: int, p_enc: str, p_k: int) -> np.ndarray:
    if p_enc == "topk":
        _check_k(p_k, C, "p_k")
        ib = khot_row_bytes(p_k, C) * n
        if len(data) != ib + 2 * p_k * n:
            raise ValueError(f"P block has {len(data)} bytes, expected {ib + 2 * p_k * n}")
        top = unpack_indices(data[:ib], n, p_k, C)
        vals = np.frombuffer(data[ib:], dtype="<f2").reshape(n, p_k).astype(np.float64)
        if not np.all(np.isfinite(vals)) or np.any(vals < 0):
            raise ValueError("top-k probabilities must be finite and non-negative")
        P = np.zeros((n, C), dtype=np.float64)
        P[np.arange(n)[:, None], top] = vals
        if n and np.any(P.sum(axis=1) <= 0):
            raise ValueError("a top-k CPM row has zero mass")
    elif p_enc in ("f16", "f32"):
        dt = "<f2" if p_enc == "f16" else "<f4"
        need = n * C * np.dtype(dt).itemsize
        if len(data) != need:
            raise ValueError(f"P block has {len(data)} bytes, expected {need}")
        P = np.frombuffer(data, dtype=dt).reshape(n, C).astype(np.float64)
        _check_probs(P, p_enc)
    else:
        raise ValueError(f"unknown P encoding {p_enc!r}; expected one of {P_ENCODINGS}")
    if n:
        P = P / P.sum(axis=1, keepdims=True)
    return P.astype(np.float32)


def decode_pseudo(block: PseudoBlock) -> tuple[np.ndarray, np.ndarray]:
    """Decode and validate a block from `encode_pseudo` -> (x, P float32 [n, C], rows sum to 1).

    x is int64 rank indices [n, k] for "khot", float32 [n, C] otherwise. Raises ValueError on
    headers out of range, wrong lengths, indices out of range or repeated, NaN/Inf, negative or
    non-normalised probabilities.
    """
    _check_block(block, PseudoBlock)
    x = _decode_x(block.x, block.n, block.C, block.k, block.x_enc)
    P = _decode_p(block.p, block.n, block.C, block.p_enc, block.p_k)
    return x, P


def decode_queries(block: QueryBlock) -> np.ndarray:
    """Inverse of `encode_queries` with the same validation as `decode_pseudo`."""
    _check_block(block, QueryBlock)
    return _decode_x(block.x, block.n, block.C, block.k, block.x_enc)


def decode_cpms(block: CpmBlock) -> np.ndarray:
    """Inverse of `encode_cpms`: float32 [n, C], rows renormalised to 1."""
    _check_block(block, CpmBlock)
    return _decode_p(block.p, block.n, block.C, block.p_enc, block.p_k)


# ---------------------------------------------------------------- validation helpers


def _check_C(C: Any) -> int:
    if not isinstance(C, int | np.integer) or isinstance(C, bool) or not 2 <= C <= MAX_CLASSES:
        raise ValueError(f"num_classes must be an int in [2, {MAX_CLASSES}], got {C!r}")
    return int(C)


def _check_k(k: Any, C: int, name: str) -> None:
    if not isinstance(k, int | np.integer) or not 1 <= k <= C:
        raise ValueError(f"{name} must be an int in [1, {C}], got {k!r}")


def _check_probs(P: np.ndarray, enc: str) -> None:
    if not np.all(np.isfinite(P)):
        raise ValueError("P contains NaN or Inf")
    if np.any(P < 0):
        raise ValueError("P contains negative probabilities")
    if P.shape[0] and np.max(np.abs(P.sum(axis=1) - 1.0)) > ROW_SUM_TOL[enc]:
        raise ValueError(f"P rows must sum to 1 (tolerance {ROW_SUM_TOL[enc]})")
