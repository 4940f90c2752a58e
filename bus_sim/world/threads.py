"""Run BLAS single-threaded: the machine's cores are shared by many robot processes, and a
multi-threaded OpenBLAS on small matrices under load is ~10x slower than one thread."""

from __future__ import annotations

import contextlib
import functools


@functools.lru_cache(maxsize=1)
def _limiter():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return None
    return threadpool_limits


def single_thread():
    """Context manager limiting BLAS/OpenMP pools to one thread (no-op without threadpoolctl)."""
    lim = _limiter()
    return lim(limits=1) if lim is not None else contextlib.nullcontext()
