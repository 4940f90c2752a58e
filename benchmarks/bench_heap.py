"""The allocator setting of agents/learning/heap.py, on and off, in fresh processes, interleaved.

    python -m benchmarks.bench_heap [--rounds 4] [--n 2000] [--sparse 0|1]

Each round starts two child processes, one with heap.keep_freed_memory() as the training
code calls it and one with it turned into a no-op (the allocator as glibc leaves it), in
alternating order. Each child distils the same k-hot set (|C| = 100, k = 10, the protocol's
step count) three times and reports its thread CPU time per distillation, its minor page
faults, its peak RSS and the digest of the last model (the setting must not change a bit of
it). The first distillation of a process carries its warm-up, so the ratio is taken on the
other two.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

from benchmarks.common import REPO, load


def child(heap_on: bool, n: int, sparse: bool) -> dict[str, object]:
    import numpy as np

    from agents.learning import heap
    from agents.learning.ccl.features import khot_to_dense, random_khot
    from agents.learning.mlp import Kernels, distill, state_digest, use_kernels

    if not heap_on:
        heap.keep_freed_memory = lambda: False  # the allocator as glibc leaves it
    rng = np.random.default_rng(100)
    C = 100
    X = khot_to_dense(random_khot(rng, n, C, 10), C)
    z = 3 * rng.standard_normal((n, C))
    P = np.exp(z - z.max(1, keepdims=True))
    P = (P / P.sum(1, keepdims=True)).astype(np.float32)
    cpu = []
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    with use_kernels(Kernels(sparse_input=sparse)):
        for _ in range(3):
            t = time.thread_time()
            model = distill(X, P, C, seed=0)
            cpu.append(time.thread_time() - t)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    return {"cpu": cpu, "faults": faults, "digest": state_digest(model), "peak_mb": peak_mb}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--n", type=int, default=2000)
    from agents.learning.kernels import Kernels

    ap.add_argument("--sparse", type=int, choices=[0, 1], default=int(Kernels().sparse_input),
                    help="embedding bag on or off (default: as the training code runs)")
    ap.add_argument("--child", choices=["on", "off"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child == "on", args.n, bool(args.sparse))))
        return
    print(f"load average before: {load()}")
    res: dict[str, list[dict[str, object]]] = {"on": [], "off": []}
    for r in range(args.rounds):
        for arm in (("on", "off") if r % 2 == 0 else ("off", "on")):
            out = subprocess.run([sys.executable, "-m", "benchmarks.bench_heap", "--child", arm,
                                  "--n", str(args.n), "--sparse", str(args.sparse)], cwd=REPO,
                                 check=True, capture_output=True, text=True).stdout
            res[arm].append(json.loads(out.splitlines()[-1]))
    print(f"distill n={args.n}, |C| = 100, embedding bag {'on' if args.sparse else 'off'}, "
          f"{args.rounds} processes per arm")
    med = {}
    for arm in ("off", "on"):
        rows = res[arm]
        later = [c for row in rows for c in row["cpu"][1:]]  # type: ignore[index]
        first = [row["cpu"][0] for row in rows]  # type: ignore[index]
        med[arm] = statistics.median(later)
        print(f"  heap setting {arm:3s}: CPU per distillation (2nd, 3rd) median {med[arm]:.3f} s,"
              f" first {statistics.median(first):.3f} s, minor page faults per process "
              f"{statistics.median([row['faults'] for row in rows]):,.0f}, peak RSS "
              f"{statistics.median([row['peak_mb'] for row in rows]):.0f} MB")  # type: ignore[misc]
    digests = {row["digest"] for arm in res for row in res[arm]}
    print(f"ratio on/off (CPU, 2nd and 3rd distillations): {med['on'] / med['off']:.3f}")
    print(f"models identical across arms and processes: {len(digests) == 1}")
    print(f"load average after: {load()}")


if __name__ == "__main__":
    main()
