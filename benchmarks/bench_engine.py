"""The studies' engine: its overhead per run against the same runs started directly, and the
science plan's wall time planned on 1, 4 and 16 workers from measured per-run times.

    python -m benchmarks.bench_engine [--null 10 200] [--repeat 3] [--smoke 2] [--workers 1 4 16]

1. Null runs (a scratch directory, a 1 KiB file back, nothing else): N of them started
   directly (studies.engine.execute + write_files, in this process, one after the other) and
   the same N through `run_plan` on an embedded LocalCluster of one worker, for two N: the
   slope is the engine's overhead per run, the intercept its fixed cost (cluster start, the
   workers' software check, shutdown).
2. Real runs: the first `--smoke` runs of the science plan `smoke` (a `fleet up` and its stage
   references each), each directly and then through the engine (a plan of that one run on a
   one-worker cluster), alternated, in the same run.
3. The science plan `seeds` on paper: the per-run times the committed results measured
   (docs/results/ccl/results.json: each run's fleet and stage-reference seconds) plus the
   engine's measured overhead, scheduled longest first onto W workers (each a 2-core machine
   like this one: a run keeps both cores busy), plus the fixed cost once.
"""

from __future__ import annotations

import argparse
import heapq
import json
import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.common import REPO, load
from studies import engine
from studies.ccl import science


def null_run(ctx: engine.RunContext) -> dict[str, bytes]:
    """A run that does nothing but bring a 1 KiB file back: the engine's own cost alone."""
    (ctx.scratch / "out.txt").write_bytes(b"x" * 1024)
    return {"out.txt": (ctx.scratch / "out.txt").read_bytes()}


def direct(tasks: list[engine.Task]) -> float:
    """Seconds to run these tasks here, one after the other, as the engine's worker would."""
    t0 = time.perf_counter()
    for t in tasks:
        res = engine.execute(t.fn, t.name, "direct", t.args)
        if res["status"] != "ok":
            raise RuntimeError(f"{t.name}: {res['error']}\n{res['log_tail']}")
        engine.write_files(t.dest, res["files"], res["record"])
    return time.perf_counter() - t0


def through_engine(tasks: list[engine.Task]) -> float:
    """Seconds for `run_plan` of these tasks on an embedded cluster of one worker."""
    t0 = time.perf_counter()
    got = engine.run_plan(tasks, jobs=1, title="bench")
    wall = time.perf_counter() - t0
    bad = [o for o in got if o.status != "ok"]
    if bad:
        raise RuntimeError("\n".join(engine.summary_lines(bad)))
    return wall


def null_tasks(root: Path, n: int, tag: str) -> list[engine.Task]:
    return [engine.Task(f"{tag}{i}", null_run, (), root / tag / f"r{i}") for i in range(n)]


def makespan(seconds: list[float], workers: int) -> float:
    """Longest-processing-time-first list scheduling of these runs onto `workers`."""
    free = [0.0] * workers
    for s in sorted(seconds, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + s)
    return max(free)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--null", type=int, nargs=2, default=[10, 200], metavar=("N1", "N2"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--smoke", type=int, default=2, help="real runs of plan smoke (0: none)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 4, 16])
    args = ap.parse_args()
    print(f"load average before: {load()}", flush=True)
    root = Path(tempfile.mkdtemp(prefix="bench-engine-"))
    n1, n2 = args.null
    # Alternated, `--repeat` times each, medians: a cluster's start varies by seconds here.
    d1s, e1s, d2s, e2s = [], [], [], []
    for k in range(args.repeat):
        d1s.append(direct(null_tasks(root, n1, f"d1-{k}-")))
        e1s.append(through_engine(null_tasks(root, n1, f"e1-{k}-")))
        d2s.append(direct(null_tasks(root, n2, f"d2-{k}-")))
        e2s.append(through_engine(null_tasks(root, n2, f"e2-{k}-")))
    d1, e1, d2, e2 = map(statistics.median, (d1s, e1s, d2s, e2s))
    per_direct = (d2 - d1) / (n2 - n1)
    per_engine = (e2 - e1) / (n2 - n1)
    overhead = per_engine - per_direct
    fixed = (e1 - per_engine * n1) - (d1 - per_direct * n1)
    print(f"null runs (median of {args.repeat}): {n1} direct {d1:.2f} s, engine {e1:.2f} s; "
          f"{n2} direct {d2:.2f} s, engine {e2:.2f} s (engine, each: "
          f"{' '.join(f'{x:.1f}' for x in e1s)} s; {' '.join(f'{x:.1f}' for x in e2s)} s)")
    print(f"per run   : direct {per_direct * 1000:.1f} ms, engine {per_engine * 1000:.1f} ms "
          f"(ratio {per_engine / per_direct:.1f}); overhead {overhead * 1000:.1f} ms per run")
    print(f"fixed     : {fixed:.2f} s per plan (cluster start, software check, shutdown)")
    if args.smoke:
        # Alternated run by run (direct, then the same run through the engine), so that both
        # see the same load on this shared machine; the engine's runs include its fixed cost.
        specs = science.plan("smoke")[:args.smoke]
        runs = [root / "smoke-direct", root / "smoke-engine"]
        for r in runs:
            r.mkdir()
        ds, es = [], []
        for s in specs:
            ds.append(direct([science.task(s, runs[0])]))
            es.append(through_engine([science.task(s, runs[1])]))
            print(f"  {s.name}: direct {ds[-1]:.1f} s, engine {es[-1]:.1f} s (load "
                  f"{load()})", flush=True)
        same = all((runs[0] / s.name / "results.csv").read_bytes()
                   == (runs[1] / s.name / "results.csv").read_bytes() for s in specs)
        print(f"smoke runs: {len(specs)} direct {sum(ds):.1f} s, engine {sum(es):.1f} s (ratio "
              f"{sum(es) / sum(ds):.3f}; {(sum(es) - sum(ds)) / len(specs):+.1f} s per run, the "
              f"fixed cost included); results.csv identical: {same}")
    meta = json.loads((REPO / "docs" / "results" / "ccl" / "results.json").read_text())
    per_run = [r["wall_seconds"] + r.get("refs_seconds", 0.0) for r in meta["runs"]]
    print(f"\nscience plan {meta['plan']}: {len(per_run)} runs, measured {sum(per_run) / 60:.1f}"
          f" min of runs (longest {max(per_run) / 60:.1f} min), + {overhead * 1000:.0f} ms "
          f"per run and {fixed:.1f} s per plan")
    one = makespan([s + overhead for s in per_run], 1) + fixed
    print(f"{'workers':>7} {'planned wall':>13} {'speed-up':>9}")
    for w in args.workers:
        wall = makespan([s + overhead for s in per_run], w) + fixed
        print(f"{w:7d} {wall / 60:9.1f} min {one / wall:9.2f}")
    print(f"load average after: {load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
