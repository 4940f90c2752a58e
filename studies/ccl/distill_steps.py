"""What fewer distillation steps would cost in accuracy: the same conditions at several budgets.

    python -m studies.ccl.distill_steps [--steps 200 100 50] [--strategies rr ...]
        [--n 5 20 100] [--scenarios 0 2 4] [--runs runs/distill_steps]
        [--jobs 2 | --scheduler tcp://HOST:PORT]

A study for a change of the method (issue 16: distillation is most of the sweep's CPU, and
almost every distillation ran the 200-step floor; the method now uses 100). Each budget runs
every condition in-process in a fresh process of its own (`--one`), one task of the studies'
engine (studies.engine: two at a time on the embedded local cluster, one per core, or on a
running cluster); its numbers come back as runs/distill_steps/<budget>/budget.json (a budget
already there is not run again), on
the science run's world (scenarios/paper_ccl.toml: 10 x 10 grid, |C| = 100, f16 P); only the
student's distillation gets the budget (`ExperimentConfig.distill_steps`; the stage-0 and
teacher models keep train.steps, so every budget meets the same teachers). Prints, per budget:
distillation CPU against
the first budget's (the baseline, measured in the same run), top-1 and retention after the
third teacher (mean +- sd over conditions, per strategy), and the differences to the baseline
condition by condition. `pipeline.distill` is wrapped at run time only to time it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from fleet.modes.ccl.claims import sd
from studies import engine, load_average


def run_budget(steps: int, strategies: list[str], ns: list[int], scenarios: list[int],
               seed: int) -> dict[str, Any]:
    """Every condition with the student's distillations at `steps` optimiser steps."""
    from agents.experience import LazySessions
    from agents.learning.ccl import experiment, pipeline
    from agents.learning.ccl.config import ExperimentConfig
    from agents.learning.ccl.wire import WireEncoding
    from bus_sim.world import World, WorldConfig

    real = pipeline.distill
    cpu = [0.0]

    def distill(*a: Any, **k: Any) -> Any:
        c0 = time.thread_time()
        try:
            return real(*a, **k)
        finally:
            cpu[0] += time.thread_time() - c0

    pipeline.distill = distill  # type: ignore[assignment]
    world = World(WorldConfig(grid_size=10, grid_classes="all"), seed=seed)
    sessions, test = LazySessions(world), world.features(world.test_date)
    cfg, cache = ExperimentConfig(distill_steps=steps), {}
    rows = {}
    for sc in scenarios:
        for s in strategies:
            for n in ns:
                last = experiment.run_condition(sessions, test, world.num_classes, s, n, sc,
                                                seed=seed, encoding=WireEncoding(p="f16"),
                                                config=cfg, cache=cache)[-1]
                rows[f"{s}/{n}/{sc}"] = (last["accuracy"], last["retention"])
    return {"steps": steps, "rows": rows, "distill_cpu": cpu[0]}


def budget_task(ctx: engine.RunContext, steps: int, strategies: list[str], ns: list[int],
                scenarios: list[int], seed: int) -> dict[str, bytes]:
    """One budget on an engine worker, in a fresh process (run_budget wraps pipeline.distill,
    its timer, where it runs); its numbers come back as budget.json."""
    ctx.run([sys.executable, "-m", "studies.ccl.distill_steps", "--one", str(steps),
             "--strategies", *strategies, "--n", *map(str, ns), "--scenarios",
             *map(str, scenarios), "--seed", str(seed), "--json", "budget.json"], "budget.log")
    return {"budget.json": (ctx.scratch / "budget.json").read_bytes()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, nargs="+", default=[200, 100, 50],
                    help="budgets; the first is the baseline (200: the method's default)")
    ap.add_argument("--strategies", nargs="+", default=["us", "rr", "entropy", "replay",
                                                        "boundary"])
    ap.add_argument("--n", type=int, nargs="+", default=[5, 20, 100])
    ap.add_argument("--scenarios", type=int, nargs="+", default=[0, 2, 4])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", default="runs/distill_steps",
                    help="where each budget's numbers come back (and are reused from)")
    engine.add_arguments(ap, jobs_help="worker processes of the embedded local cluster, one "
                         "budget each at a time (default 2: one per core)")
    ap.add_argument("--one", type=int, metavar="STEPS", help=argparse.SUPPRESS)
    ap.add_argument("--json", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one is not None:  # one budget, in this process (what budget_task starts)
        if not args.json:
            ap.error("--one needs --json FILE (where the budget's numbers go)")
        Path(args.json).write_text(json.dumps(run_budget(args.one, args.strategies, args.n,
                                                         args.scenarios, args.seed)))
        return 0
    grid = json.dumps([args.strategies, args.n, args.scenarios, args.seed])
    tag = hashlib.sha256(grid.encode()).hexdigest()[:10]  # a budget's folder: its grid too
    dest = {st: Path(args.runs) / f"steps{st}-{tag}" for st in args.steps}
    print(f"load average before: {load_average()}", flush=True)
    t0 = time.perf_counter()
    tasks = [engine.Task(f"steps{st}", budget_task, (st, args.strategies, args.n,
                                                     args.scenarios, args.seed), dest[st])
             for st in args.steps]
    outcomes = engine.run_plan_cli(tasks, prog="distill_steps", scheduler=args.scheduler,
                                   jobs=args.jobs or 2, title="distill-steps")
    if isinstance(outcomes, int):
        return outcomes
    failed = [o for o in outcomes if o.status not in ("ok", "skipped")]
    if failed:
        print("\n".join(engine.summary_lines(failed)), file=sys.stderr)
        return 1
    out = [json.loads((dest[st] / "budget.json").read_text()) for st in args.steps]
    print(f"load average after: {load_average()}; {time.perf_counter() - t0:.0f} s")
    base = out[0]
    print(f"{len(base['rows'])} conditions (strategies {' '.join(args.strategies)}; N {args.n};"
          f" scenarios {args.scenarios}; seed {args.seed}), top-1 / retention after teacher 3")
    print(f"{'steps':>5} {'distill CPU s':>13} {'ratio':>6} {'top-1 mean+-sd':>15} "
          f"{'retention':>14} {'d top-1 mean':>12} {'|d| max':>8}")
    for o in out:
        acc = [v[0] for v in o["rows"].values()]
        ret = [v[1] for v in o["rows"].values()]
        d = [o["rows"][k][0] - base["rows"][k][0] for k in base["rows"]]
        print(f"{o['steps']:5d} {o['distill_cpu']:13.1f} "
              f"{o['distill_cpu'] / base['distill_cpu']:6.3f} "
              f"{statistics.mean(acc):7.4f}+-{sd(acc):.4f} "
              f"{statistics.mean(ret):7.4f}+-{sd(ret):.3f} {statistics.mean(d):+12.4f} "
              f"{max(abs(x) for x in d):8.4f}")
    print("\nper strategy, top-1 after teacher 3 (mean over N and scenarios):")
    print(f"{'strategy':10s} " + " ".join(f"{o['steps']:>8d}" for o in out))
    for s in args.strategies:
        vals = [statistics.mean(v[0] for k, v in o["rows"].items() if k.split("/")[0] == s)
                for o in out]
        print(f"{s:10s} " + " ".join(f"{v:8.4f}" for v in vals))
    print("\nper N, top-1 after teacher 3 (mean over strategies and scenarios):")
    for n in args.n:
        vals = [statistics.mean(v[0] for k, v in o["rows"].items() if k.split("/")[1] == str(n))
                for o in out]
        print(f"N={n:<8d} " + " ".join(f"{v:8.4f}" for v in vals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
