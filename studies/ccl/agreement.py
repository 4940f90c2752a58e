"""Do the sweep's accuracies survive a change of kernels? Cells re-run in-process vs a results.csv.

    python -m studies.ccl.agreement [--n 10] [--scenarios 0 1] [--csv PATH/results.csv]

Runs the named cells of the paper sweep (every strategy of the committed sweep at the given N
and scenarios, the sweep's wire encodings) with the engine that the robots run, once with the
default kernels (agents.learning.mlp.Kernels()) and once with every speed-up that changes
float rounding turned off (the arithmetic of the earlier code), and prints per cell the
largest absolute difference in top-1 and macro accuracy to the CSV, and between the two runs.
Exit code 1 if a difference to the CSV exceeds the replay tolerance (--tol, 0.01 absolute,
docs/recordings.md). It was written for the one-seed 64-class sweep (docs/results/ccl/results.csv
as of commit b4218e9); the science run's file (level / variant / seed columns, 100 classes) is
refused: pass that older file with --csv.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from studies import REPO, load_average

STRATEGIES = ("us", "rr", "entropy", "replay", "prior", "mixup", "boundary")


def read_cells(path: Path) -> dict[tuple[str, int, int, int], tuple[float, float]]:
    with open(path) as fh:
        if "level" in (csv.DictReader(fh).fieldnames or []):
            raise SystemExit(f"{path} is a science-run file (levels, seeds, 100 classes); this "
                             "check compares the 64-class one-seed sweep (see the docstring)")
        fh.seek(0)
        return {(r["strategy"], int(r["n"]), int(r["scenario"]), int(r["stage"])):
                (float(r["accuracy"]), float(r["macro_accuracy"])) for r in csv.DictReader(fh)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--csv", type=Path, default=REPO / "docs/results/ccl/results.csv")
    ap.add_argument("--strategies", nargs="*", default=list(STRATEGIES))
    ap.add_argument("--n", type=int, nargs="*", default=[10])
    ap.add_argument("--scenarios", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--tol", type=float, default=0.01)
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the run with the earlier arithmetic")
    args = ap.parse_args()

    from agents.experience import LazySessions
    from agents.learning.ccl.experiment import ExperimentConfig, run_condition
    from agents.learning.ccl.wire import WireEncoding
    from agents.learning.mlp import Kernels, use_kernels
    from bus_sim.world import World, WorldConfig

    cells = read_cells(args.csv)
    world = World(WorldConfig(grid_size=10), seed=0)
    sessions, test = LazySessions(world), world.features(world.test_date)
    enc, cfg = WireEncoding(x_dense="f16", p="f16"), ExperimentConfig()
    runs = {"default kernels": Kernels()}
    if not args.no_reference:
        runs["earlier arithmetic"] = Kernels.earlier()
    print(f"load average before: {load_average()}")
    got: dict[str, dict[tuple[str, int, int, int], tuple[float, float]]] = {}
    for name, kernels in runs.items():
        cache: dict = {}
        got[name] = {}
        t = time.perf_counter()
        with use_kernels(kernels):
            for j in args.scenarios:
                for s in args.strategies:
                    for n in args.n:
                        for r in run_condition(sessions, test, world.num_classes, s, n, j,
                                               seed=0, encoding=enc, config=cfg, cache=cache):
                            got[name][(s, n, j, r["stage"])] = (r["accuracy"],
                                                                r["macro_accuracy"])
        print(f"{name}: {len(got[name])} rows in {time.perf_counter() - t:.1f} s")
    print(f"load average after: {load_average()}")
    worst = 0.0
    print(f"{'strategy':9s} {'N':>3s} {'j':>2s} {'stage':>5s} {'csv top-1':>9s} "
          + " ".join(f"{'d top-1/macro ' + k[:8]:>24s}" for k in runs))
    for key in sorted(got["default kernels"]):
        if key not in cells:
            print(f"{key}: not in {args.csv}")
            return 1
        ref = cells[key]
        line = f"{key[0]:9s} {key[1]:3d} {key[2]:2d} {key[3]:5d} {ref[0]:9.4f}"
        for name in runs:
            a, m = got[name][key]
            d = (abs(a - ref[0]), abs(m - ref[1]))
            if name == "default kernels":
                worst = max(worst, *d)
            line += f" {d[0]:11.4f} / {d[1]:.4f}"
        print(line)
    print(f"largest |difference| to {args.csv.name} with the default kernels (top-1 or macro, "
          f"{len(got['default kernels'])} rows): {worst:.4f} (tolerance {args.tol})")
    if not args.no_reference:
        between = max(max(abs(a - b) for a, b in zip(got["default kernels"][k],
                                                      got["earlier arithmetic"][k],
                                                      strict=True))
                      for k in got["default kernels"])
        same = sum(got["default kernels"][k] == got["earlier arithmetic"][k]
                   for k in got["default kernels"])
        print(f"largest |difference| default kernels vs earlier arithmetic: {between:.4f} "
              f"({same} of {len(got['default kernels'])} rows identical)")
    return 0 if worst <= args.tol else 1


if __name__ == "__main__":
    raise SystemExit(main())
