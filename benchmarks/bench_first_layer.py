"""The MLP's kernels, interleaved: dense first layer vs embedding bag, Adam loop vs fused.

    python -m benchmarks.bench_first_layer [--classes 64 103] [--rounds 5]

On k-hot RRF inputs (k = 10, Sec. V-A (7)) with the paper's 4,096 hidden units, one thread:
a distillation of n samples (the protocol's step count, TrainConfig) at a small set (n = 40,
batches of 40: the N = 1..2 cells) and a large one (n = 2,000, batches of 128), and one
forward pass over 4,000 queries (a teacher's program round at N = 100). Each variant of
agents.learning.kernels.Kernels is run in turn, in ABBA order over the rounds, so load
changes on the shared machine hit all alike; medians of this thread's CPU time (less
sensitive to other users' load than wall time, which is printed beside it), and the ratio to
the baseline (the earlier code's kernels: dense first layer, Adam loop) of the same run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.common import load, random_probs

VARIANTS = {
    "baseline: dense, Adam loop": dict(fused_adam=False, sparse_input=False),
    "dense, fused Adam (default)": dict(fused_adam=True, sparse_input=False),
    "embedding bag, fused Adam": dict(fused_adam=True, sparse_input=True),
}


def khot(rng: np.random.Generator, n: int, C: int, k: int = 10) -> np.ndarray:
    from agents.learning.ccl.features import khot_to_dense, random_khot

    return khot_to_dense(random_khot(rng, n, C, k), C)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--classes", type=int, nargs="*", default=[64, 103])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--hidden", type=int, default=4096)
    args = ap.parse_args()

    from agents.learning.mlp import Kernels, TrainConfig, distill, predict_proba, use_kernels

    cfg = TrainConfig(hidden=args.hidden)
    print(f"load average before: {load()}")
    for C in args.classes:
        rng = np.random.default_rng(C)
        sets = {}
        for n in (40, 2000):
            X = khot(rng, n, C)
            sets[n] = (X, random_probs(rng, n, C))
        Q = khot(rng, 4000, C)
        tasks = {f"distill n={n} ({cfg.epochs_for(n)} epochs)": (lambda X=X, P=P, C=C: distill(
            X, P, C, seed=0, config=cfg)) for n, (X, P) in sets.items()}
        tasks["forward 4,000 queries"] = None  # needs a model of the variant: built below
        times: dict[tuple[str, str], list[float]] = {}
        walls: dict[tuple[str, str], list[float]] = {}
        names = list(VARIANTS)
        for r in range(args.rounds):
            for v in (names if r % 2 == 0 else names[::-1]):
                with use_kernels(Kernels(**VARIANTS[v])):
                    model = None
                    for t, f in tasks.items():
                        t0, w0 = time.thread_time(), time.perf_counter()
                        if f is None:
                            predict_proba(model, Q)
                        else:
                            model = f()
                        times.setdefault((t, v), []).append(time.thread_time() - t0)
                        walls.setdefault((t, v), []).append(time.perf_counter() - w0)
        print(f"\n|C| = {C}, hidden {args.hidden}, k = 10, {args.rounds} rounds (medians)")
        for t in tasks:
            base = statistics.median(times[(t, names[0])])
            for v in names:
                m = statistics.median(times[(t, v)])
                w = statistics.median(walls[(t, v)])
                print(f"  {t:30s} {v:30s} CPU {1e3 * m:8.1f} ms  ratio {m / base:5.2f}"
                      f"   (wall {1e3 * w:8.1f} ms)")
    print(f"\nload average after: {load()}")


if __name__ == "__main__":
    main()
