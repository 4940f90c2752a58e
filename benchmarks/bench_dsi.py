"""DSI benchmarks: solve time vs baselines, bytes per statistics message, Aggregator throughput.

Run: python -m benchmarks.bench_dsi [--dim 4096 --classes 100]
Speed is printed as ratios to baselines measured in the same run (one BLAS thread).
"""

from __future__ import annotations

import argparse
import time

import msgspec
import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from agents.learning.analytic import Aggregator, Statistics, one_hot
from protocol import stats as wire


def _best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def _data(n: int, dim: int, classes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, dim)).astype(np.float32)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    return X, one_hot(rng.integers(0, classes, n), classes)


def bench_solve(dim: int, classes: int, n: int, lam: float, repeat: int) -> None:
    X, Y = _data(n, dim, classes, seed=0)
    t0 = time.perf_counter()
    stats = Statistics(dim, classes, keep_raw=False).update(X, Y)
    t_acc = time.perf_counter() - t0
    R, Q = stats.R, stats.Q
    A = R + lam * np.eye(dim)
    t_ours, W = _best(lambda: stats.solve(lam), repeat)
    t_cho, W_cho = _best(lambda: sla.cho_solve(sla.cho_factor(A), Q), repeat)
    t_inv, W_inv = _best(lambda: np.linalg.inv(A) @ Q, repeat)
    rel = lambda a: float(np.linalg.norm(a - W_cho) / np.linalg.norm(W_cho))  # noqa: E731
    res = lambda w: float(np.linalg.norm(A @ w - Q) / np.linalg.norm(Q))  # noqa: E731
    print(
        f"## solve W = (R + lam I)^-1 Q, D={dim}, C={classes}, N={n}, lam={lam}, best of {repeat}"
    )
    print(f"accumulate R, Q from N samples (syrk): {t_acc:.2f} s")
    print(
        f"Statistics.solve          {t_ours:7.3f} s  ratio to inv: {t_ours / t_inv:.2f}"
        f"  rel. residual {res(W):.1e}"
    )
    print(
        f"scipy cho_factor+cho_solve{t_cho:7.3f} s  ratio to inv: {t_cho / t_inv:.2f}"
        f"  rel. residual {res(W_cho):.1e}"
    )
    print(
        f"np.linalg.inv(R) @ Q      {t_inv:7.3f} s  ratio to inv: 1.00"
        f"  rel. residual {res(W_inv):.1e}"
    )
    print(
        f"|W_ours - W_cho| / |W_cho| = {rel(W):.1e};  |W_inv - W_cho| / |W_cho| = {rel(W_inv):.1e}"
    )


def bench_bytes(dim: int, classes: int) -> None:
    dense = wire.dense_nbytes(dim, classes)
    naive = wire.naive_nbytes(dim, classes)
    print(f"\n## bytes per statistics message, D={dim}, C={classes}")
    print(f"naive dense R (D^2) + Q (DC), float64: {naive:,} B")
    print(f"ours, dense mode (triangle + Q + yy): {dense:,} B  = {dense / naive:.3f} x naive")
    row = wire.raw_nbytes(dim, classes, 1, "<f4", "idx32")
    print(
        f"raw mode: {row:,} B per sample (float32 x + int32 label); raw is chosen while "
        f"n < {-(-dense // row):,} samples"
    )
    print("n samples | mode | predicted payload B | msgpack-packed B | x naive")
    for n in (1, 10, 100, 1000, -(-dense // row) - 1, -(-dense // row), 10000):
        X, Y = _data(n, dim, classes, seed=n)
        s = Statistics(dim, classes).update(X, Y)
        msg = s.to_message()
        mode, pred = wire.predicted_bytes(dim, classes, n, raw_dtypes=s.raw_dtypes())
        assert wire.payload_nbytes(msg) == pred and wire.mode_of(msg) == mode
        packed = len(msgspec.msgpack.encode(msg))
        print(f"{n:9d} | {mode:5s}| {pred:19,d} | {packed:16,d} | {packed / naive:.4f}")


def bench_aggregator(dim: int, classes: int, k: int, n_per: int, check_psd: bool) -> None:
    msgs = []
    for i in range(k):
        X, Y = _data(n_per, dim, classes, seed=100 + i)
        msgs.append(Statistics(dim, classes).update(X, Y).to_message())
    mode = wire.mode_of(msgs[0])
    agg = Aggregator(dim, classes, check_psd=check_psd)
    t0 = time.perf_counter()
    for i, m in enumerate(msgs):
        agg.add(f"r{i}", 0, m)
    _ = agg.total  # includes summing any pending raw increments into R
    t_new = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i, m in enumerate(msgs):
        agg.add(f"r{i}", 0, m)  # duplicates: digest only
    t_dup = time.perf_counter() - t0
    print(
        f"D={dim:5d} C={classes} {mode:5s} n/msg={n_per:5d} psd_check={check_psd!s:5s}: "
        f"{k / t_new:9.1f} msg/s new, {k / t_dup:9.1f} msg/s duplicates ({k} messages)"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dim", type=int, default=4096)
    p.add_argument("--classes", type=int, default=100)
    p.add_argument("--samples", type=int, default=5000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--parts", nargs="+", default=["solve", "bytes", "aggregator"])
    a = p.parse_args()
    with threadpool_limits(1):
        if "solve" in a.parts:
            bench_solve(a.dim, a.classes, a.samples, 1.0, a.repeat)
        if "bytes" in a.parts:
            bench_bytes(a.dim, a.classes)
        if "aggregator" not in a.parts:
            return 0
        print("\n## Aggregator throughput (in-process: decode + validate + sum)")
        bench_aggregator(a.dim, a.classes, 3, 5000, check_psd=True)
        bench_aggregator(a.dim, a.classes, 3, 5000, check_psd=False)
        bench_aggregator(a.dim, a.classes, 1000, 10, check_psd=True)
        bench_aggregator(512, a.classes, 50, 2000, check_psd=True)
        bench_aggregator(512, a.classes, 50, 2000, check_psd=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
