"""numpy arrays on the wire without pickle: [dtype, shape, raw little-endian bytes]."""

from __future__ import annotations

import math

import msgspec
import numpy as np

# Only plain little-endian numeric dtypes cross the bus; object arrays never do.
ALLOWED_DTYPES = ("<f2", "<f4", "<f8", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8")
MAX_NDIM = 4
MAX_ELEMENTS = 64 * 1024 * 1024


class Array(msgspec.Struct, array_like=True, frozen=True):
    """A numpy array as a msgpack array `[dtype: str, shape: [int...], data: bin]`."""

    dtype: str
    shape: list[int]
    data: bytes

    def __post_init__(self) -> None:
        if self.dtype not in ALLOWED_DTYPES:
            raise ValueError(f"array dtype {self.dtype!r} not allowed; allowed: {ALLOWED_DTYPES}")
        if len(self.shape) > MAX_NDIM or any(d < 0 for d in self.shape):
            raise ValueError(f"array shape {self.shape} invalid (ndim <= {MAX_NDIM}, dims >= 0)")
        n = math.prod(self.shape)
        if n > MAX_ELEMENTS:
            raise ValueError(f"array of {n} elements exceeds the limit {MAX_ELEMENTS}")
        if n * np.dtype(self.dtype).itemsize != len(self.data):
            raise ValueError(
                f"array data has {len(self.data)} bytes, shape {self.shape} of {self.dtype} "
                f"needs {n * np.dtype(self.dtype).itemsize}"
            )


def pack(a: np.ndarray) -> Array:
    """Wrap a numpy array for the wire (converted to little-endian, C order)."""
    a = np.asarray(a)
    dt = a.dtype.newbyteorder("<") if a.dtype.byteorder not in ("|", "<", "=") else a.dtype
    a = np.ascontiguousarray(a, dtype=dt)
    return Array(dtype=a.dtype.str, shape=list(a.shape), data=a.tobytes())


def unpack(arr: Array, *, finite: bool = True) -> np.ndarray:
    """Rebuild the numpy array (a read-only view copy); reject NaN/Inf unless finite=False."""
    out = np.frombuffer(arr.data, dtype=np.dtype(arr.dtype)).reshape(arr.shape).copy()
    if finite and out.dtype.kind == "f" and not np.isfinite(out).all():
        raise ValueError("array contains NaN or Inf")
    return out
