"""Additive sufficient statistics R = sum x x^T, Q = sum x y^T of ridge regression (DSI).

Appendix A defines R_k = sum x x^T + lambda I per robot; we keep the *raw* sums and add lambda
exactly once, in :meth:`Statistics.solve`, so that sum_k R_k over any number of robots and any
split of the data is the pooled Gram matrix and W = (R + lambda I)^-1 Q is the pooled ridge
solution (the paper's per-robot lambda I would make the fleet sum carry K * lambda).

While a robot has seen so few samples that sending them would cost fewer bytes than the
dense statistics, it keeps them (``keep_raw=True``); R, Q are then derived from the samples
with one fixed arithmetic, so a receiver of the raw message rebuilds the same sums.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla
from scipy.linalg.blas import dsyrk

from protocol import stats as wire
from protocol.stats import StatsValidationError


def _gram_upper(X64: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Upper triangle of X^T X (Fortran order) via BLAS syrk; adds into ``out`` if given."""
    if out is None:
        return dsyrk(1.0, X64.T, trans=0, lower=0)
    return dsyrk(1.0, X64.T, beta=1.0, c=out, trans=0, lower=0, overwrite_c=1)


def _symmetric(upper: np.ndarray) -> np.ndarray:
    return np.triu(upper) + np.triu(upper, 1).T


def check_X(X: Any, dim: int) -> np.ndarray:
    """X as a finite real array [n, dim], or StatsValidationError / TypeError."""
    X = np.asarray(X)
    if X.dtype.kind not in "fiu" or X.dtype.kind == "b":
        raise TypeError(f"X must be a real numeric array, got dtype {X.dtype}")
    if X.ndim != 2 or X.shape[1] != dim:
        raise StatsValidationError("shape", f"X has shape {X.shape}, expected (n, {dim})")
    if not np.all(np.isfinite(X)):
        raise StatsValidationError("non_finite", "X contains NaN or Inf")
    return X


def check_Y(Y: Any, n: int, classes: int) -> np.ndarray:
    """Y as one-hot/soft rows [n, classes] or integer labels [n] (converted to indices)."""
    Y = np.asarray(Y)
    if Y.dtype.kind not in "fiu" or Y.dtype.kind == "b":
        raise TypeError(f"Y must be a real numeric array, got dtype {Y.dtype}")
    if Y.ndim == 1 and Y.dtype.kind in "iu":
        if Y.shape[0] != n:
            raise StatsValidationError("shape", f"labels have length {Y.shape[0]}, expected {n}")
        if n and (Y.min() < 0 or Y.max() >= classes):
            raise StatsValidationError("shape", f"label outside [0, {classes})")
        return Y.astype(np.int32)
    if Y.ndim != 2 or Y.shape != (n, classes):
        raise StatsValidationError("shape", f"Y has shape {Y.shape}, expected ({n}, {classes})")
    if not np.all(np.isfinite(Y)):
        raise StatsValidationError("non_finite", "Y contains NaN or Inf")
    return Y


def _compact_Y(Y: np.ndarray) -> np.ndarray:
    """One-hot float rows become int32 indices (exact); other rows stay float."""
    if Y.ndim == 1:
        return Y
    if Y.size and np.all((Y == 0) | (Y == 1)) and np.all(Y.sum(axis=1) == 1):
        return np.argmax(Y, axis=1).astype(np.int32)
    return Y.astype(np.float32 if Y.dtype == np.float32 else np.float64)


def _dense_Y(Y: np.ndarray, classes: int, dtype: Any = np.float64) -> np.ndarray:
    if Y.ndim == 2:
        return Y.astype(dtype, copy=False)
    out = np.zeros((Y.shape[0], classes), dtype=dtype)
    out[np.arange(Y.shape[0]), Y] = 1.0
    return out


class Statistics:
    """Sufficient statistics of a linear least-squares classifier over ``dim`` features.

    Holds R = sum x x^T (float64), Q = sum x y^T (float64), yy = diag(Y^T Y) (per class)
    and the sample count. ``a + b`` merges; ``solve(lam)`` returns W = (R + lam I)^-1 Q by Cholesky.
    """

    def __init__(self, dim: int, classes: int, *, keep_raw: bool = True) -> None:
        wire.validate_shapes(dim, classes)
        self.dim = int(dim)
        self.classes = int(classes)
        self.keep_raw = bool(keep_raw)
        self._n = 0
        self._yy = np.zeros(classes)
        self._Ru: np.ndarray | None = None  # upper triangle valid, Fortran order (dense mode)
        self._Q: np.ndarray | None = None
        self._rx: list[np.ndarray] | None = [] if keep_raw else None  # raw mode buffers
        self._ry: list[np.ndarray] | None = [] if keep_raw else None
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if not keep_raw:
            self._Ru = np.zeros((dim, dim), order="F")
            self._Q = np.zeros((dim, classes))

    # ------------------------------------------------------------------ state access
    @property
    def count(self) -> int:
        return self._n

    @property
    def is_raw(self) -> bool:
        """True while every sample seen is still held (the raw wire mode is available)."""
        return self._rx is not None

    def _sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(upper R, Q, yy); in raw mode derived from the samples with a fixed arithmetic."""
        if self._rx is None:
            return self._Ru, self._Q, self._yy  # type: ignore[return-value]
        if self._cache is None:
            X, Y = self.raw_samples()
            X64 = X.astype(np.float64)
            Y64 = _dense_Y(Y, self.classes)
            Ru = _gram_upper(X64) if X64.shape[0] else np.zeros((self.dim, self.dim), order="F")
            Q = X64.T @ Y64
            self._cache = (Ru, Q, np.sum(Y64 * Y64, axis=0))
        return self._cache

    @property
    def R(self) -> np.ndarray:
        """Full symmetric R = sum x x^T (a new array)."""
        return _symmetric(self._sums()[0])

    @property
    def Q(self) -> np.ndarray:
        """Q = sum x y^T (a copy)."""
        return self._sums()[1].copy()

    @property
    def yy(self) -> np.ndarray:
        """diag(Y^T Y) [classes] (a copy), needed by generalised cross-validation of lambda."""
        return self._sums()[2].copy()

    def raw_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) held in raw mode; Y is int32 indices if every row is one-hot, else float."""
        if self._rx is None or self._ry is None:
            raise ValueError("statistics no longer hold their samples (dense mode)")
        if not self._rx:
            return np.zeros((0, self.dim), np.float32), np.zeros(0, np.int32)
        xdt = np.float32 if all(x.dtype == np.float32 for x in self._rx) else np.float64
        X = np.concatenate([x.astype(xdt, copy=False) for x in self._rx])
        if all(y.ndim == 1 for y in self._ry):
            return X, np.concatenate(self._ry)
        floats = [y for y in self._ry if y.ndim == 2]
        ydt = np.float32 if all(y.dtype == np.float32 for y in floats) else np.float64
        return X, np.concatenate([_dense_Y(y, self.classes, ydt) for y in self._ry])

    def raw_dtypes(self) -> tuple[str, str] | None:
        """Wire dtype tags (x, y) of the held samples, or None in dense mode."""
        if self._rx is None or self._ry is None:
            return None
        if not self._rx:
            return "<f4", "idx32"
        xdt = "<f4" if all(x.dtype == np.float32 for x in self._rx) else "<f8"
        if all(y.ndim == 1 for y in self._ry):
            return xdt, "idx32"
        floats = [y for y in self._ry if y.ndim == 2]
        return xdt, "<f4" if all(y.dtype == np.float32 for y in floats) else "<f8"

    # ------------------------------------------------------------------ updates
    def update(self, X: Any, Y: Any) -> Statistics:
        """Accumulate samples X [n, dim] with targets Y [n, classes] (or int labels [n]).

        Validates everything before touching state: bad input raises and changes nothing.
        """
        X = check_X(X, self.dim)
        Y = check_Y(Y, X.shape[0], self.classes)
        if X.shape[0] == 0:
            return self
        if self._rx is not None and self._ry is not None:
            xs = X.astype(np.float32 if X.dtype in (np.float32, np.float16) else np.float64)
            self._rx.append(xs.copy())
            self._ry.append(_compact_Y(Y).copy())
            self._n += X.shape[0]
            self._cache = None
            self._maybe_densify()
            return self
        self._accumulate(X, Y)
        return self

    def _accumulate(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Dense-mode sums += validated samples (syrk straight into R: no D x D temporary)."""
        X64 = np.ascontiguousarray(X, dtype=np.float64)
        Y64 = _dense_Y(Y, self.classes)
        _gram_upper(X64, out=self._Ru)
        self._Q += X64.T @ Y64
        self._yy += np.sum(Y64 * Y64, axis=0)
        self._n += X.shape[0]

    def _maybe_densify(self) -> None:
        dt = self.raw_dtypes()
        if dt is None:
            return
        mode, _ = wire.predicted_bytes(self.dim, self.classes, self._n, raw_dtypes=dt)
        if mode == wire.MODE_DENSE:
            self.densify()

    def densify(self) -> Statistics:
        """Drop the held samples, keeping their sums (raw mode becomes unavailable)."""
        if self._rx is None:
            return self
        Ru, Q, yy = self._sums()
        self._Ru = np.asfortranarray(Ru.copy())
        self._Q = Q.copy()
        self._yy = yy.copy()
        self._rx = self._ry = None
        self._cache = None
        return self

    def copy(self) -> Statistics:
        out = Statistics(self.dim, self.classes, keep_raw=self.keep_raw)
        out._n, out._yy = self._n, self._yy.copy()
        if self._rx is not None and self._ry is not None:
            out._rx, out._ry = list(self._rx), list(self._ry)  # chunks are never mutated
            out._cache = self._cache
        else:
            out._rx = out._ry = None
            out._Ru = self._Ru.copy(order="F")  # type: ignore[union-attr]
            out._Q = self._Q.copy()  # type: ignore[union-attr]
        return out

    def __add__(self, other: Statistics) -> Statistics:
        """Merge two statistics of the same shape (sum of R, Q, yy and counts)."""
        if not isinstance(other, Statistics):
            return NotImplemented
        if (self.dim, self.classes) != (other.dim, other.classes):
            raise StatsValidationError(
                "shape",
                f"cannot merge statistics of shape {(self.dim, self.classes)} "
                f"and {(other.dim, other.classes)}",
            )
        if self.is_raw and other.is_raw:
            out = self.copy()
            out._rx += other._rx  # type: ignore[operator]
            out._ry += other._ry  # type: ignore[operator]
            out._n += other._n
            out._cache = None
            out._maybe_densify()
            return out
        a, b = self._sums(), other._sums()
        out = Statistics(self.dim, self.classes, keep_raw=False)
        out.keep_raw = self.keep_raw and other.keep_raw
        out._Ru = np.asfortranarray(a[0] + b[0])
        out._Q = a[1] + b[1]
        out._yy = a[2] + b[2]
        out._n = self._n + other._n
        return out

    def __iadd__(self, other: Statistics) -> Statistics:
        if not isinstance(other, Statistics):
            return NotImplemented
        if not self.is_raw and (self.dim, self.classes) == (other.dim, other.classes):
            if other.is_raw:  # add the few samples directly (cheaper than their D x D Gram)
                if other._n:
                    self._accumulate(*other.raw_samples())
                return self
            Ru, Q, yy = other._sums()
            self._Ru += Ru  # type: ignore[operator]
            self._Q += Q  # type: ignore[operator]
            self._yy += yy
            self._n += other._n
            return self
        merged = self + other
        self.__dict__.update(merged.__dict__)
        return self

    # ------------------------------------------------------------------ solving
    def factor(self, lam: float) -> tuple[np.ndarray, bool]:
        """Cholesky factor of R + lam I (scipy cho_factor form), lam added exactly once."""
        lam = float(lam)
        if not np.isfinite(lam) or lam < 0:
            raise ValueError(f"lam must be finite and >= 0, got {lam}")
        A = np.array(self._sums()[0], order="F", copy=True)
        A[np.diag_indices(self.dim)] += lam
        try:
            return sla.cho_factor(A, lower=False, overwrite_a=True, check_finite=False)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"R + {lam:g} I is not positive definite (count={self._n}, dim={self.dim}); "
                "use a larger lam"
            ) from None

    def solve(self, lam: float, Q: np.ndarray | None = None) -> np.ndarray:
        """W = (R + lam I)^-1 Q (Appendix A, closed-form solution), dim x classes."""
        factor = self.factor(lam)
        return sla.cho_solve(factor, self._sums()[1] if Q is None else Q, check_finite=False)

    def check_psd(self) -> None:
        """The wire format's PSD test (protocol.stats.validate_sums) with scipy's in-place
        Cholesky of R + delta I, delta = PSD_RTOL * max(1, max diag R); raises not_psd."""
        if self._rx is not None:
            return  # a Gram matrix of finite samples is PSD by construction
        A = np.array(self._Ru, order="F", copy=True)
        diag = np.diagonal(A).copy()
        if np.any(diag < 0):
            raise StatsValidationError("not_psd", "R has a negative diagonal entry")
        _cholesky_shifted(A, diag)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_sums(
        cls, R: Any, Q: Any, count: int, yy: Any, *, check_psd: bool = True
    ) -> Statistics:
        """Statistics from dense sums; validated (shape, count, finite, symmetric, PSD)."""
        R = np.asarray(R, dtype=np.float64)
        Q = np.asarray(Q, dtype=np.float64)
        yy = np.asarray(yy, dtype=np.float64)
        wire.validate_sums(R, Q, count, yy, check_psd=check_psd)
        out = cls(R.shape[0], Q.shape[1], keep_raw=False)
        out._Ru = np.asfortranarray(R.copy())
        out._Q = Q.copy()
        out._yy = yy.copy()
        out._n = int(count)
        return out

    @classmethod
    def raw_union(cls, dim: int, classes: int, parts: list[Statistics]) -> Statistics:
        """Raw statistics holding every sample of the raw `parts`, never densified (so that
        an aggregator adds them all to its total in one syrk)."""
        out = cls(dim, classes)
        for p in parts:
            if not p.is_raw or (p.dim, p.classes) != (dim, classes):
                raise StatsValidationError("shape", f"raw_union needs raw statistics of shape "
                                           f"{(dim, classes)}, got {p!r}")
            out._rx += p._rx  # type: ignore[operator]
            out._ry += p._ry  # type: ignore[operator]
            out._n += p.count
        return out

    @classmethod
    def from_message(cls, msg: wire.StatsBody, *, check_psd: bool = True) -> Statistics:
        """Decode, validate and rebuild statistics from a wire body (protocol.stats)."""
        # The PSD test runs in check_psd (scipy's in-place Cholesky, same tolerance): about
        # twice as fast at D = 4,096 as numpy's, which decode_stats uses to stay numpy-only.
        stats = cls.from_decoded(wire.decode_stats(msg, check_psd=False))
        if check_psd:
            stats.check_psd()
        return stats

    @classmethod
    def from_decoded(cls, dec: wire.DecodedStats) -> Statistics:
        """Statistics from a decoded, validated wire message (see protocol.stats)."""
        if dec.mode == wire.MODE_DENSE:
            out = cls(dec.dim, dec.classes, keep_raw=False)
            out._Ru = dec.R.T  # symmetric: its transpose is a Fortran-ordered view, no copy
            out._Q = dec.Q
            out._yy = dec.yy
            out._n = dec.count
            return out
        out = cls(dec.dim, dec.classes, keep_raw=True)
        if dec.count:
            out._rx = [dec.X]  # type: ignore[list-item]
            out._ry = [dec.Y]  # type: ignore[list-item]
            out._n = dec.count
        return out

    def to_message(self, *, allow_raw: bool = True, seq: int = 0) -> wire.StatsBody:
        """Wire body in the smaller exact mode (see protocol.stats.predicted_bytes)."""
        mode, _ = wire.predicted_bytes(
            self.dim, self.classes, self._n, raw_dtypes=self.raw_dtypes() if allow_raw else None
        )
        if mode == wire.MODE_RAW:
            X, Y = self.raw_samples()
            return wire.encode_raw(X, Y, self.classes, seq=seq)
        Ru, Q, yy = self._sums()
        return wire.encode_dense(Ru, Q, self._n, yy, seq=seq)

    def __repr__(self) -> str:
        mode = "raw" if self.is_raw else "dense"
        return f"Statistics(dim={self.dim}, classes={self.classes}, count={self._n}, {mode})"


def _full_upper(tri: np.ndarray, dim: int) -> np.ndarray:
    """A Fortran-ordered [dim, dim] array whose upper triangle is the packed `tri` (row by row
    in C order is column by column in Fortran order: each row's slice lands contiguously)."""
    A = np.zeros((dim, dim), order="F")
    off = 0
    for i in range(dim):
        A[i, i:] = tri[off:off + dim - i]
        off += dim - i
    return A


def check_psd_packed(tri: np.ndarray, dim: int) -> None:
    """The wire format's PSD test (as Statistics.check_psd) of a packed triangle."""
    A = _full_upper(tri, dim)
    _cholesky_shifted(A, np.diagonal(A).copy())


def _cholesky_shifted(A: np.ndarray, diag: np.ndarray) -> None:
    """The PSD test proper (protocol.stats.validate_sums): scipy's in-place Cholesky of the
    upper triangle of A + delta I, delta = PSD_RTOL * max(1, max diag); A is overwritten."""
    A[np.diag_indices(A.shape[0])] += wire.PSD_RTOL * max(1.0, float(diag.max()))
    try:
        sla.cho_factor(A, lower=False, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError:
        raise StatsValidationError(
            "not_psd", f"R is not positive semi-definite within {wire.PSD_RTOL:g} relative"
        ) from None


class PackedSums:
    """Dense statistics summed in their wire form: R's packed upper triangle, Q, yy, count."""

    def __init__(self, dim: int, classes: int) -> None:
        self.dim, self.classes = int(dim), int(classes)
        self.tri = np.zeros(wire.triangle_len(dim))
        self.Q = np.zeros((dim, classes))
        self.yy = np.zeros(classes)
        self.count = 0

    def add(self, tri: np.ndarray, Q: np.ndarray, yy: np.ndarray, count: int) -> None:
        self.tri += tri
        self.Q += Q
        self.yy += yy
        self.count += int(count)

    def statistics(self) -> Statistics:
        out = Statistics(self.dim, self.classes, keep_raw=False)
        out._Ru = _full_upper(self.tri, self.dim)
        out._Q, out._yy, out._n = self.Q.copy(), self.yy.copy(), self.count
        return out

    def message(self, seq: int = 0) -> wire.StatsDense:
        return wire.StatsDense(seq=int(seq), dim=self.dim, classes=self.classes,
                               count=self.count, R=self.tri.astype("<f8").tobytes(),
                               Q=np.ascontiguousarray(self.Q, "<f8").tobytes(),
                               yy=self.yy.astype("<f8").tobytes())
