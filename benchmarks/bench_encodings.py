"""Bytes per CCL pseudo-sample for every wire encoding vs the paper's "< 128 bits" k-hot RRF.

Run: python -m benchmarks.bench_encodings [--classes 100 64] [--n 2000]
Byte counts are exact (predicted_bytes, checked against a real encode); speeds are measured
in this run, with dense-float32 tobytes/frombuffer as the baseline.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import random_probs
from protocol.pseudo import (
    decode_pseudo,
    encode_pseudo,
    khot_row_bytes,
    p_row_bytes,
    predicted_bytes,
    x_row_bytes,
)

PAPER_BITS = 128  # Sec. V-A (7): a 100-dim k-hot RRF sample costs less than 128 bits


def _data(n: int, C: int, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    idx = np.argsort(rng.random((n, C)), axis=1)[:, :k]
    P = random_probs(rng, n, C)
    dense = np.zeros((n, C), np.float32)
    dense[np.arange(n)[:, None], idx] = 1.0 / np.arange(1, k + 1)
    return idx, dense, P


def _time(fn, reps: int = 5) -> float:
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--classes", type=int, nargs="+", default=[100, 64])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--k", type=int, default=10)
    args = ap.parse_args()
    k = args.k
    for C in args.classes:
        idx, dense, P = _data(args.n, C, k)
        print(f"\n|C| = {C}, k = {k}, n = {args.n} samples")
        print(f"x alone: khot {x_row_bytes('khot', C, k)} B "
              f"({khot_row_bytes(k, C) * 8} bits incl. padding, {k * int(np.ceil(np.log2(C)))} "
              f"bits of indices) vs paper < {PAPER_BITS} bits; f16 {x_row_bytes('f16', C, k)} B;"
              f" f32 {x_row_bytes('f32', C, k)} B")
        base = _time(lambda d=dense: np.frombuffer(d.tobytes(), np.float32))
        print(f"{'x_enc':>5} {'p_enc':>5} {'B/sample':>9} {'bits/x':>7} {'x/paper':>8} "
              f"{'enc+dec us/sample':>18} {'vs f32 copy':>12}")
        for x_enc in ("khot", "f16", "f32"):
            x = idx if x_enc == "khot" else dense
            for p_enc in ("topk", "f16", "f32"):
                msg = encode_pseudo(x, P, num_classes=C, x_enc=x_enc, p_enc=p_enc, p_k=k)
                got = len(msg.x) + len(msg.p)
                want = predicted_bytes(args.n, C, x_enc, p_enc, k, k)
                assert got == want, (x_enc, p_enc, got, want)
                per = got / args.n
                assert per == x_row_bytes(x_enc, C, k) + p_row_bytes(p_enc, C, k)

                def rt(x=x, x_enc=x_enc, p_enc=p_enc, P=P, C=C):
                    decode_pseudo(encode_pseudo(x, P, num_classes=C, x_enc=x_enc, p_enc=p_enc,
                                                p_k=k))
                t = _time(rt)
                xbits = x_row_bytes(x_enc, C, k) * 8
                print(f"{x_enc:>5} {p_enc:>5} {per:9.0f} {xbits:7d} {xbits / PAPER_BITS:8.2f} "
                      f"{1e6 * t / args.n:18.2f} {t / base:12.1f}")


if __name__ == "__main__":
    main()
