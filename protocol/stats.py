"""Wire format and validation of DSI sufficient statistics (R, Q, count); numpy only.

A statistics message is a typed body, one kind per mode, carrying the sender's statistics
sequence number `seq`. Two modes carry the same information exactly:

* ``StatsDense`` (mode ``"dense"``) -- the upper triangle of the symmetric R = sum x x^T
  (float64, row-major, little-endian), Q = sum x y^T (float64, row-major) and
  yy = diag(Y^T Y), the per-class sum of y^2 (float64 [C]);
* ``StatsRaw`` (mode ``"raw"``) -- the samples (X, Y) themselves, from which the receiver
  rebuilds R, Q and yy with the same arithmetic as the sender (Appendix A, eqs. for R_k and
  Q_k, without lambda).

The sender picks whichever is smaller; the array payload size of either mode is given in
advance by :func:`predicted_bytes` (the sum of ``len()`` of the body's byte strings).
Received statistics are validated (shapes, count, finite, symmetric, positive semi-definite)
and rejected with :class:`StatsValidationError`, whose ``code`` names the failed check.

This module imports neither zenoh nor torch, nor the learning code: :func:`decode_stats`
returns plain numpy arrays (``Statistics.from_message`` of agents.learning.analytic builds
the in-process object from a message).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.messages import MAX_CLASSES, Body

MODE_DENSE = "dense"
MODE_RAW = "raw"
MAX_DIM = 16384  # the world's largest descriptor_dim
MAX_SEQ = 1_000_000

# dtype tags of raw X / Y payloads.
X_DTYPES = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8")}
Y_DTYPES = {"<f4": np.dtype("<f4"), "<f8": np.dtype("<f8"), "idx32": np.dtype("<i4")}

# Validation tolerances (documented in docs/dsi.md).
SYMMETRY_RTOL = 1e-12  # |R - R^T|_max <= SYMMETRY_RTOL * max(1, max|R|)
PSD_RTOL = 1e-9  # R + PSD_RTOL * max(1, max diag R) * I must admit a Cholesky factor

ERROR_CODES = ("non_finite", "asymmetric", "not_psd", "shape", "count", "format")


class StatsValidationError(ValueError):
    """Received or constructed statistics are malformed; ``code`` says which check failed."""

    def __init__(self, code: str, message: str) -> None:
        if code not in ERROR_CODES:
            raise ValueError(f"unknown StatsValidationError code {code!r}")
        super().__init__(f"[{code}] {message}")
        self.code = code


# ----------------------------------------------------------------------------- sizes


def triangle_len(dim: int) -> int:
    """Number of entries in the upper triangle (with diagonal) of a dim x dim matrix."""
    return dim * (dim + 1) // 2


def dense_nbytes(dim: int, classes: int) -> int:
    """Array payload bytes of a dense message: triangle(R) + Q + yy, all float64."""
    return 8 * (triangle_len(dim) + dim * classes + classes)


def raw_nbytes(
    dim: int, classes: int, count: int, xdtype: str = "<f4", ydtype: str = "idx32"
) -> int:
    """Array payload bytes of a raw message of ``count`` samples."""
    if xdtype not in X_DTYPES or ydtype not in Y_DTYPES:
        raise ValueError(f"unknown raw dtypes x={xdtype!r} y={ydtype!r}")
    y_row = 4 if ydtype == "idx32" else Y_DTYPES[ydtype].itemsize * classes
    return count * (dim * X_DTYPES[xdtype].itemsize + y_row)


def naive_nbytes(dim: int, classes: int) -> int:
    """Bytes of the naive dense message: full R (D^2) + Q (DC) as float64."""
    return 8 * (dim * dim + dim * classes)


def predicted_bytes(
    dim: int,
    classes: int,
    count: int,
    *,
    raw_dtypes: tuple[str, str] | None = None,
) -> tuple[str, int]:
    """Mode and array payload size that ``Statistics.to_message`` will choose.

    ``raw_dtypes`` is ``(xdtype, ydtype)`` of the raw samples the sender still holds, or None
    when it holds none (then the message is dense). Ties go to dense.
    """
    dense = dense_nbytes(dim, classes)
    if raw_dtypes is None:
        return MODE_DENSE, dense
    raw = raw_nbytes(dim, classes, count, *raw_dtypes)
    return (MODE_RAW, raw) if raw < dense else (MODE_DENSE, dense)


# ----------------------------------------------------------------------------- bodies


def check_header(dim: int, classes: int, count: int, seq: int) -> None:
    """The shape, count and sequence number of a statistics (or model) message."""
    if not 1 <= dim <= MAX_DIM or not 1 <= classes <= MAX_CLASSES:
        raise StatsValidationError("shape", f"dim {dim} and classes {classes} must lie in "
                                   f"1..{MAX_DIM} and 1..{MAX_CLASSES}")
    if count < 0:
        raise StatsValidationError("count", f"count must be >= 0, got {count}")
    if not 0 <= seq <= MAX_SEQ:
        raise StatsValidationError("format", f"seq {seq} out of range 0..{MAX_SEQ}")


class _StatsHeader(Body):
    """The fields every statistics body starts with (on the wire, in this order)."""

    seq: int
    dim: int
    classes: int
    count: int

    def __post_init__(self) -> None:
        check_header(self.dim, self.classes, self.count, self.seq)


class StatsDense(_StatsHeader):
    """Sufficient statistics, dense: R's upper triangle (row-major), Q [dim, classes], yy."""

    R: bytes
    Q: bytes
    yy: bytes


class StatsRaw(_StatsHeader):
    """Sufficient statistics as the samples themselves (smaller while count < ~dim / 2)."""

    xdtype: str
    ydtype: str
    X: bytes
    Y: bytes


StatsBody = StatsDense | StatsRaw


def mode_of(body: StatsBody) -> str:
    """"dense" or "raw": the statistics' wire mode, which is also their message kind."""
    return MODE_DENSE if isinstance(body, StatsDense) else MODE_RAW


def payload_nbytes(body: StatsBody) -> int:
    """Sum of the lengths of the body's byte strings (what predicted_bytes predicts)."""
    return sum(len(getattr(body, f)) for f in body.__struct_fields__
               if isinstance(getattr(body, f), bytes))


# ----------------------------------------------------------------------------- validation


def validate_shapes(dim: int, classes: int) -> None:
    """dim and classes must be positive Python/numpy integers."""
    for name, v in (("dim", dim), ("classes", classes)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v <= 0:
            raise StatsValidationError("shape", f"{name} must be a positive integer, got {v!r}")


def validate_count(count: Any) -> int:
    """count must be a non-negative integer."""
    if isinstance(count, bool) or not isinstance(count, int | np.integer):
        raise StatsValidationError("count", f"count must be an integer, got {type(count).__name__}")
    if count < 0:
        raise StatsValidationError("count", f"count must be >= 0, got {count}")
    return int(count)


def validate_sums(
    R: np.ndarray,
    Q: np.ndarray,
    count: int,
    yy: np.ndarray,
    *,
    dim: int | None = None,
    classes: int | None = None,
    check_psd: bool = True,
    check_symmetry: bool = True,
) -> None:
    """Check dense statistics; raise StatsValidationError naming the first failed check.

    Order: shape, count, non_finite, asymmetric, not_psd. The PSD test is a Cholesky of
    R + delta I with delta = PSD_RTOL * max(1, max diag R): it passes every true Gram matrix
    (rounding makes its smallest eigenvalue at worst about -D * eps * |R|, far above -delta)
    and rejects any R with an eigenvalue below about -delta. It costs one O(D^3) factor.
    """
    R = np.asarray(R)
    Q = np.asarray(Q)
    if R.ndim != 2 or R.shape[0] != R.shape[1]:
        raise StatsValidationError("shape", f"R must be square, got shape {R.shape}")
    d = R.shape[0] if dim is None else dim
    if R.shape != (d, d):
        raise StatsValidationError("shape", f"R has shape {R.shape}, expected {(d, d)}")
    c = (Q.shape[1] if Q.ndim == 2 else -1) if classes is None else classes
    if Q.ndim != 2 or Q.shape != (d, c):
        raise StatsValidationError("shape", f"Q has shape {Q.shape}, expected {(d, c)}")
    yy = np.asarray(yy)
    if yy.shape != (c,):
        raise StatsValidationError("shape", f"yy has shape {yy.shape}, expected ({c},)")
    n = validate_count(count)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(Q)) and np.all(np.isfinite(yy))):
        raise StatsValidationError("non_finite", "R, Q or yy contains NaN or Inf")
    if np.any(yy < 0):
        raise StatsValidationError("not_psd", "yy = diag(Y^T Y) must be >= 0")
    if n == 0 and (np.any(R) or np.any(Q) or np.any(yy)):
        raise StatsValidationError("count", "count is 0 but R, Q or yy is non-zero")
    if check_symmetry:  # skipped for R rebuilt from a triangle: symmetric by construction
        scale = max(1.0, float(np.max(np.abs(R)))) if R.size else 1.0
        if np.max(np.abs(R - R.T), initial=0.0) > SYMMETRY_RTOL * scale:
            raise StatsValidationError("asymmetric", "R is not symmetric within tolerance")
    diag = np.diagonal(R)
    if np.any(diag < 0):
        raise StatsValidationError("not_psd", "R has a negative diagonal entry")
    if check_psd and d > 0:
        delta = PSD_RTOL * max(1.0, float(diag.max()))
        try:
            np.linalg.cholesky(R + delta * np.eye(d))
        except np.linalg.LinAlgError:
            raise StatsValidationError(
                "not_psd", f"R is not positive semi-definite within {PSD_RTOL:g} relative"
            ) from None


def validate_raw(X: np.ndarray, Y: np.ndarray, dim: int, classes: int) -> None:
    """Check raw samples: shapes and finiteness (their Gram matrix is PSD by construction)."""
    if X.ndim != 2 or X.shape[1] != dim:
        raise StatsValidationError("shape", f"X has shape {X.shape}, expected (n, {dim})")
    if Y.ndim != 2 or Y.shape != (X.shape[0], classes):
        raise StatsValidationError(
            "shape", f"Y has shape {Y.shape}, expected ({X.shape[0]}, {classes})"
        )
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise StatsValidationError("non_finite", "raw X or Y contains NaN or Inf")


# ----------------------------------------------------------------------------- encode/decode


def pack_triangle(R_upper: np.ndarray) -> bytes:
    """Upper triangle incl. diagonal, row by row, float64 LE (only the upper part is read)."""
    A = np.ascontiguousarray(R_upper, dtype="<f8")
    return b"".join(A[i, i:].tobytes() for i in range(A.shape[0]))


def unpack_triangle(tri: np.ndarray, dim: int) -> np.ndarray:
    """Full symmetric [dim, dim] float64 matrix from its packed upper triangle."""
    R = np.empty((dim, dim))
    off = 0
    for i in range(dim):  # row slices: far cheaper than triu_indices fancy indexing at D = 4096
        R[i, i:] = tri[off : off + dim - i]
        R[i:, i] = tri[off : off + dim - i]
        off += dim - i
    return R


def encode_dense(R_upper: np.ndarray, Q: np.ndarray, count: int, yy: np.ndarray, *,
                 seq: int = 0) -> StatsDense:
    """Dense message from R (only its upper triangle is read), Q, count and yy."""
    dim, classes = Q.shape
    return StatsDense(seq=int(seq), dim=int(dim), classes=int(classes), count=int(count),
                      R=pack_triangle(R_upper), Q=np.ascontiguousarray(Q, dtype="<f8").tobytes(),
                      yy=np.ascontiguousarray(yy, dtype="<f8").tobytes())


def encode_raw(X: np.ndarray, Y: np.ndarray, classes: int, *, seq: int = 0) -> StatsRaw:
    """Raw message; Y is either an int32 index vector [n] (one-hot rows) or a float [n, C]."""
    xdt = X.dtype.newbyteorder("<").str
    if Y.ndim == 1:
        ydt = "idx32"
        ybytes = np.ascontiguousarray(Y, dtype="<i4").tobytes()
    else:
        ydt = Y.dtype.newbyteorder("<").str
        ybytes = np.ascontiguousarray(Y, dtype=ydt).tobytes()
    if xdt not in X_DTYPES or ydt not in Y_DTYPES:
        raise ValueError(f"unsupported raw dtypes x={xdt} y={ydt}")
    return StatsRaw(seq=int(seq), dim=int(X.shape[1]), classes=int(classes),
                    count=int(X.shape[0]), xdtype=xdt, ydtype=ydt,
                    X=np.ascontiguousarray(X, dtype=xdt).tobytes(), Y=ybytes)


@dataclass(frozen=True)
class DecodedStats:
    """A decoded message: dense sums (R full symmetric) or raw samples (Y as given on wire)."""

    mode: str
    dim: int
    classes: int
    count: int
    R: np.ndarray | None = None
    Q: np.ndarray | None = None
    yy: np.ndarray | None = None
    X: np.ndarray | None = None
    Y: np.ndarray | None = None  # int32 [n] when ydtype == "idx32", else float [n, C]


def _buffer(b: bytes, key: str, dtype: np.dtype, n_items: int) -> np.ndarray:
    if not isinstance(b, bytes):
        raise StatsValidationError("format", f"field {key!r} has type {type(b).__name__}")
    if len(b) != n_items * dtype.itemsize:
        raise StatsValidationError(
            "shape", f"field {key!r} has {len(b)} bytes, expected {n_items * dtype.itemsize}"
        )
    return np.frombuffer(b, dtype=dtype).copy()


def diagonal_offsets(dim: int) -> np.ndarray:
    """Positions of R's diagonal in its packed upper triangle (row by row)."""
    i = np.arange(dim)
    return i * dim - i * (i - 1) // 2


def dense_arrays(body: StatsDense) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(packed triangle, Q [dim, classes], yy, count) of a dense body, read-only views of its
    bytes, checked like `decode_stats` but for the PSD test (which needs the full R): the
    lengths against the shapes, the count, finiteness, R's diagonal and yy >= 0."""
    if not isinstance(body, StatsDense):
        raise StatsValidationError("format", f"expected a dense body, got {type(body).__name__}")
    dim, classes = body.dim, body.classes
    validate_shapes(dim, classes)
    count = validate_count(body.count)
    f8 = np.dtype("<f8")
    for name, n in (("R", triangle_len(dim)), ("Q", dim * classes), ("yy", classes)):
        b = getattr(body, name)
        if len(b) != n * 8:
            raise StatsValidationError("shape", f"field {name!r} has {len(b)} bytes, "
                                       f"expected {n * 8}")
    tri = np.frombuffer(body.R, f8)
    Q = np.frombuffer(body.Q, f8).reshape(dim, classes)
    yy = np.frombuffer(body.yy, f8)
    if not (np.isfinite(tri).all() and np.isfinite(Q).all() and np.isfinite(yy).all()):
        raise StatsValidationError("non_finite", "R, Q or yy contains NaN or Inf")
    if np.any(yy < 0):
        raise StatsValidationError("not_psd", "yy = diag(Y^T Y) must be >= 0")
    if count == 0 and (tri.any() or Q.any() or yy.any()):
        raise StatsValidationError("count", "count is 0 but R, Q or yy is non-zero")
    if np.any(tri[diagonal_offsets(dim)] < 0):
        raise StatsValidationError("not_psd", "R has a negative diagonal entry")
    return tri, Q, yy, count


def decode_stats(body: StatsBody, *, check_psd: bool = True) -> DecodedStats:
    """Decode and validate a statistics body into numpy arrays (no Statistics object)."""
    if not isinstance(body, StatsDense | StatsRaw):
        raise StatsValidationError(
            "format", f"expected a statistics body, got {type(body).__name__}")
    dim, classes = body.dim, body.classes
    validate_shapes(dim, classes)
    count = validate_count(body.count)
    if isinstance(body, StatsDense):
        tri = _buffer(body.R, "R", np.dtype("<f8"), triangle_len(dim))
        Q = _buffer(body.Q, "Q", np.dtype("<f8"), dim * classes).reshape(dim, classes)
        yy = _buffer(body.yy, "yy", np.dtype("<f8"), classes)
        R = unpack_triangle(tri, dim)
        validate_sums(
            R, Q, count, yy, dim=dim, classes=classes, check_psd=check_psd, check_symmetry=False
        )
        return DecodedStats(MODE_DENSE, dim, classes, count, R=R, Q=Q, yy=yy)
    xdt, ydt = body.xdtype, body.ydtype
    if xdt not in X_DTYPES or ydt not in Y_DTYPES:
        raise StatsValidationError("format", f"unknown raw dtypes x={xdt!r} y={ydt!r}")
    X = _buffer(body.X, "X", X_DTYPES[xdt], count * dim).reshape(count, dim)
    if ydt == "idx32":
        Y = _buffer(body.Y, "Y", Y_DTYPES[ydt], count)
        if np.any((Y < 0) | (Y >= classes)):
            raise StatsValidationError("shape", f"label index outside [0, {classes})")
        dense_y = np.zeros((count, classes))
        dense_y[np.arange(count), Y] = 1.0
        validate_raw(X, dense_y, dim, classes)
    else:
        Y = _buffer(body.Y, "Y", Y_DTYPES[ydt], count * classes).reshape(count, classes)
        validate_raw(X, Y, dim, classes)
    return DecodedStats(MODE_RAW, dim, classes, count, X=X, Y=Y)
