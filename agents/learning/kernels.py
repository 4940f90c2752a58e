"""How the MLP's arithmetic is carried out, never what it computes: kernels and row layouts.

Every option here computes the same function and the same update rule as the plain dense,
per-operation code; they differ from it only in the order in which floats are summed and
rounded (docs/ccl.md, "Speed"), which is why each is measured against that code on the
sweep's cells (studies/ccl/agreement.py) and can be turned off (`Kernels.earlier()`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

# Rows per forward pass of predict_proba: the hidden activations of 512 rows (8 MB at 4,096
# hidden units) stay in cache, where 4,096 rows (64 MB) do not (2.5x faster, measured).
CHUNK_ROWS = 512


@dataclass(frozen=True)
class Kernels:
    """fused_adam: torch's fused Adam kernel (one pass over each parameter) instead of the
    per-operation loop; the same update (Kingma & Ba, Algorithm 1) with its intermediate
    values rounded in another order.

    sparse_input: inputs whose rows have at most `sparse_max_fill` x |C| non-zeros (the k-hot
    RRF of Sec. V-A (7): k = 10 of |C|) enter the first layer as an embedding bag, the sum of
    their k weighted rows of W1^T, instead of a dense |C| x hidden product; W1 is then stored
    column-major so that each class's row of W1^T is contiguous. Dense rows (the CPM input, US
    queries) keep the dense product. On the machine of 2026-12-15 it was no faster than MKL's
    dense product; on the VM of 2026-12-21 it took 11-14 % less CPU per distillation at
    |C| = 100 in-process (benchmarks/bench_first_layer.py), but through the fleet, together
    with agents/learning/heap.py, three same-run A/Bs gave 0.70, 0.99 and 0.92 of the earlier
    CPU time (benchmarks/bench_fleet_revs.py, docs/benchmarks.md). It changes float rounding,
    so the committed results would change with it: it stays off until it is shown to pay
    through the fleet and the science is re-run with it.
    """

    fused_adam: bool = True
    sparse_input: bool = False
    sparse_max_fill: float = 0.25

    @staticmethod
    def earlier() -> Kernels:
        """Every float-rounding change off: the arithmetic of the code before the speed work."""
        return Kernels(fused_adam=False, sparse_input=False)


_current = Kernels()


def current() -> Kernels:
    return _current


@contextlib.contextmanager
def use_kernels(kernels: Kernels) -> Iterator[None]:
    """Run with other kernels (benchmarks and the agreement check compare them)."""
    global _current
    prev, _current = _current, kernels
    try:
        yield
    finally:
        _current = prev


def sparse_rows(X: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(indices int64 [n, m], values float32 [n, m]) of every row's non-zeros, in ascending
    column order, if no row has more than m = sparse_max_fill x |C| of them; else None.

    Rows with fewer than m non-zeros are padded with zero-valued entries of a zero column,
    which add an exact 0 to the bag's sum.
    """
    k = current()
    if not k.sparse_input:
        return None
    nz = X != 0
    m = int(nz.sum(axis=1).max()) if X.shape[0] else 0
    if m == 0 or m > k.sparse_max_fill * X.shape[1]:
        return None
    order = np.argsort(~nz, axis=1, kind="stable")[:, :m]  # non-zero columns first
    return order.astype(np.int64), np.ascontiguousarray(np.take_along_axis(X, order, axis=1))


def chunks(n: int, batch_size: int) -> Iterator[tuple[int, int]]:
    """Row ranges of predict_proba: each batch_size block cut into near-equal parts of at
    least CHUNK_ROWS rows (a block smaller than 2 x CHUNK_ROWS stays whole).

    Cutting only into parts of >= 512 rows changes no bit of a dense forward pass against one
    pass per block: a GEMM's rows come out bit-identical for any row count above a small
    threshold (below 16 rows MKL takes another kernel; measured on this machine).
    """
    for s in range(0, n, batch_size):
        m = min(batch_size, n - s)
        parts = max(1, m // CHUNK_ROWS)
        bounds = [s + (m * i) // parts for i in range(parts + 1)]
        yield from zip(bounds[:-1], bounds[1:], strict=True)
