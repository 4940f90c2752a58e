"""The living-fleet study: every encounter policy x strategy x seed as its own `fleet up` run,
then one comparison (docs/fleet.md, results in docs/results/fleet/).

    python -m studies.living.study scenarios/fleet8.toml [scenarios/fleet64.toml ...]
        --out docs/results/fleet [--policies traveller gossip novelty]
        [--strategies rr boundary] [--learners memory paper] [--seeds 0 1 2]
        [--only POLICY:STRATEGY:LEARNER ...] [--runs runs/fleet_study] [--report-only]
        [--jobs N | --scheduler tcp://HOST:PORT]

Each base scenario must be a living fleet (mode "living") with top-level `name` and `seed` and
[living] `policy` and `strategy` lines; each run replaces those four (and `learner`, given
`--learners`). Each run is one task of
the studies' engine (studies.engine: a fresh `fleet up` process on a worker of an embedded local
cluster, `--jobs` at a time, default one, since a living fleet uses the cores; or
`--scheduler tcp://HOST:PORT`); its results.json and scenario.toml come back into `--runs`/<run>/
(the robots' logs and MCAPs stay in the worker's scratch directory, removed after the run). A
run folder that already holds an `ok` results.json of the same scenario text is reused (so an
interrupted study goes on where it stopped). `--out` receives the plots, results.csv,
summary.md and study.json.
"""

from __future__ import annotations

import argparse
import functools
import json
import re
import sys
from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.runs import open_run
from studies import engine
from studies.living.report import write_report

DEFAULTS = {"policies": ["traveller", "gossip", "novelty"], "strategies": ["rr", "boundary"],
            "seeds": [0, 1, 2]}


def variant(text: str, *, name: str, seed: int, policy: str, strategy: str,
            learner: str | None = None) -> str:
    """The base scenario's text with these four values (ValueError if a line is missing) and,
    if given, its [living] `learner` (set after the `strategy` line when the base has none)."""
    out = text
    if learner is not None:
        line = re.compile(r"(?m)^learner\s*=.*$")
        if line.search(out):
            out = line.sub(f'learner = "{learner}"', out, count=1)
        else:
            out = re.sub(r"(?m)^(strategy\s*=.*)$", rf'\1\nlearner = "{learner}"', out, count=1)
    for key, value, table in (("name", f'"{name}"', None), ("seed", str(seed), None),
                              ("policy", f'"{policy}"', "living"),
                              ("strategy", f'"{strategy}"', "living")):
        pattern = re.compile(rf"(?m)^{key}\s*=.*$")
        if not pattern.search(out):
            raise ValueError(f"the base scenario has no `{key} = ...` line "
                             f"({'in [' + table + ']' if table else 'at the top'})")
        out = pattern.sub(f"{key} = {value}", out, count=1)
    return out


def finished(run_dir: Path, text: str) -> bool:
    """The folder holds an `ok` run of this very scenario text (a later study reuses it)."""
    done, toml = run_dir / "results.json", run_dir / "scenario.toml"
    if not (done.is_file() and toml.is_file() and toml.read_text() == text):
        return False
    try:
        return json.loads(done.read_text()).get("status") == "ok"
    except (json.JSONDecodeError, AttributeError):
        return False


def run_task(ctx: engine.RunContext, name: str, text: str) -> dict[str, bytes]:
    """One run on an engine worker: `fleet up` of this variant in the scratch directory; its
    results.json and scenario.toml come back (RunFailed with the log's tail unless ok)."""
    out = ctx.fleet_up(name, text)
    res = json.loads((out / "results.json").read_text())
    if res.get("status") != "ok":
        raise engine.RunFailed(f"{name}: fleet up wrote status {res.get('status')!r}",
                               engine.tail(ctx.scratch / "fleet.log"))
    return {f: (out / f).read_bytes() for f in ("results.json", "scenario.toml")}


def _said(task: engine.Task, outcome: engine.Outcome) -> None:
    if outcome.status != "ok":
        return
    res = json.loads((task.dest / "results.json").read_text())
    f = res["living"]
    print(f"  {task.name}: top-1 {f['timeline'][0]['top1_mean']:.3f} -> "
          f"{f['timeline'][-1]['top1_mean']:.3f}, {f['timeline'][-1]['kt_bytes']:,} B, "
          f"{res['wall_seconds']:.0f} s", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.living.study",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="+", help="base scenarios (one grid each)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", default="runs/fleet_study")
    ap.add_argument("--policies", nargs="+", default=DEFAULTS["policies"])
    ap.add_argument("--strategies", nargs="+", default=DEFAULTS["strategies"])
    ap.add_argument("--seeds", type=int, nargs="+", default=DEFAULTS["seeds"])
    ap.add_argument("--learners", nargs="+", default=None,
                    help="[living] learner values (memory, paper); default: the base's")
    ap.add_argument("--only", nargs="+", default=None, metavar="POLICY:STRATEGY:LEARNER",
                    help="run only these combinations of the grid")
    ap.add_argument("--report-only", action="store_true", help="only aggregate finished runs")
    engine.add_arguments(ap, jobs_help="worker processes of the embedded local cluster, one "
                         "run each at a time (default 1: a living fleet uses the cores)")
    args = ap.parse_args(argv)
    try:
        bases = []
        for path in args.scenario:
            sc, text = scenario_mod.load(path)
            if sc.mode != "living":
                raise scenario_mod.ScenarioError(f"{path}: not a living fleet "
                                                 "(mode = 'living')")
            bases.append((sc, text))
        variants = []
        learners = args.learners or [None]
        only = set(args.only) if args.only else None
        for seed, (sc, text), learner in ((s, b, lr) for s in args.seeds for b in bases
                                          for lr in learners):
            # seed by seed, every base and condition of a seed before the next: a study cut
            # short has whole seeds
            for policy in args.policies:
                for strategy in args.strategies:
                    if only is not None and f"{policy}:{strategy}:{learner}" not in only:
                        continue
                    tag = f"-{learner}" if learner else ""
                    name = f"{sc.name}-{policy}-{strategy}{tag}-s{seed}"
                    t = variant(text, name=name, seed=seed, policy=policy,
                                strategy=strategy, learner=learner)
                    scenario_mod.parse(t, name)  # every variant valid before anything runs
                    variants.append((name, t))
    except (scenario_mod.ScenarioError, ValueError) as e:
        print(f"fleet study: {e}", file=sys.stderr)
        return 2
    runs = Path(args.runs)
    if not args.report_only:
        tasks = [engine.Task(name, run_task, (name, t), runs / name,
                             done=functools.partial(finished, text=t)) for name, t in variants]
        runs.mkdir(parents=True, exist_ok=True)
        outcomes = engine.run_plan_cli(tasks, prog="fleet study", scheduler=args.scheduler,
                                       jobs=args.jobs or 1, title="living-study",
                                       on_outcome=_said)
        if isinstance(outcomes, int):
            return outcomes
        failed = [o for o in outcomes if o.status not in ("ok", "skipped")]
        if failed:
            print("fleet study: " + "\n".join(engine.summary_lines(failed)), file=sys.stderr)
            return 1
    results = [open_run(runs / name).results for name, _ in variants
               if (runs / name / "results.json").exists()]
    command = "python -m studies.living.study " + " ".join(argv if argv is not None
                                                        else sys.argv[1:])
    written = write_report(results, Path(args.out), command=command)
    print(f"fleet study: {len(results)} runs; wrote {', '.join(p.name for p in written)} in "
          f"{args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
