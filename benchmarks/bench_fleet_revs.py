"""The same `fleet up` on two revisions of this repository, interleaved: wall and CPU time.

    python -m benchmarks.bench_fleet_revs [--baseline REV] [--scenario FILE] [--rounds 2]

The baseline revision (default: the commit before the speed work of 2026-12-21) is checked
out into a temporary git worktree; each round runs the scenario once from it and once from
this checkout, in alternating order, so machine load hits both alike. CPU time is that of
every process the run started (the supervisor and its robots, from getrusage of the waited-
for children). Prints per arm the medians and the ratio this/baseline, and how many of the
results.csv accuracies differ between the arms (a kernel change may round differently).
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import REPO, load

BASELINE = "02a7e6e"  # main before the embedding bag went on and agents/learning/heap.py
SCENARIO = REPO / "benchmarks" / "scenarios" / "ccl_ab.toml"


def run(checkout: Path, scenario: Path, out: Path) -> tuple[float, float]:
    """(wall s, CPU s of the run's processes) of one `fleet up` started in `checkout`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # Before the package was reorganised by concern, the command line was fleet/cli.py.
    cli = "fleet.cli.main" if (checkout / "fleet" / "cli" / "main.py").exists() else "fleet.cli"
    subprocess.run([sys.executable, "-m", cli, "up", str(scenario), "--out", str(out), "--quiet"],
                   cwd=checkout, check=True, env={**os.environ, "PYTHONPATH": ""})
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def accuracies(out: Path) -> dict[tuple[str, ...], str]:
    with open(out / "results.csv") as fh:
        return {(r["strategy"], r["n"], r["scenario"], r["stage"]): r["accuracy"]
                for r in csv.DictReader(fh)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--scenario", type=Path, default=SCENARIO)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-revs-"))
    base = tmp / "baseline"
    subprocess.run(["git", "worktree", "add", "-q", "--detach", str(base), args.baseline],
                   cwd=REPO, check=True)
    print(f"load average before: {load()}")
    arms = {"baseline": base, "this": REPO}
    times: dict[str, list[tuple[float, float]]] = {a: [] for a in arms}
    try:
        for r in range(args.rounds):
            for arm in (("baseline", "this") if r % 2 == 0 else ("this", "baseline")):
                out = tmp / f"{arm}-{r}"
                times[arm].append(run(arms[arm], args.scenario.resolve(), out))
                print(f"  round {r} {arm:8s} wall {times[arm][-1][0]:7.1f} s   "
                      f"CPU {times[arm][-1][1]:7.1f} s", flush=True)
        a, b = accuracies(tmp / "baseline-0"), accuracies(tmp / "this-0")
        same_arm = accuracies(tmp / f"this-{args.rounds - 1}") == b
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=REPO,
                       check=False)
    med = {arm: (statistics.median(w for w, _ in ts), statistics.median(c for _, c in ts))
           for arm, ts in times.items()}
    print(f"{args.scenario.name}: baseline {args.baseline} against this checkout, "
          f"{args.rounds} runs each (medians)")
    for arm, (w, c) in med.items():
        print(f"  {arm:8s} wall {w:7.1f} s   CPU {c:7.1f} s")
    print(f"ratio this/baseline: wall {med['this'][0] / med['baseline'][0]:.3f}, "
          f"CPU {med['this'][1] / med['baseline'][1]:.3f}")
    diff = [k for k in a if a[k] != b.get(k)]
    print(f"accuracies differing between the arms: {len(diff)} of {len(a)} rows "
          f"(largest {max((abs(float(a[k]) - float(b[k])) for k in diff), default=0.0):.4f}); "
          f"this checkout's runs identical to each other: {same_arm}")
    print(f"load average after: {load()}")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
