"""The living-fleet study: every encounter policy x strategy x seed as its own `fleet up` run,
then one comparison (docs/fleet.md, results in docs/results/fleet/).

    python -m studies.living.study scenarios/fleet8.toml [scenarios/fleet64.toml ...]
        --out docs/results/fleet [--policies traveller gossip novelty]
        [--strategies rr boundary] [--learners memory paper] [--seeds 0 1 2]
        [--only POLICY:STRATEGY:LEARNER ...] [--runs runs/fleet_study] [--report-only]

Each base scenario must be a living fleet (mode "living") with top-level `name` and `seed` and
[living] `policy` and `strategy` lines; each run replaces those four (and `learner`, given
`--learners`). Runs go one at a time
(each a fresh `fleet up` process) into `--runs`; a run folder that already holds an `ok`
results.json of the same scenario text is reused (so an interrupted study goes on where it
stopped). `--out` receives the plots, results.csv, summary.md and study.json.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

from fleet import scenario as scenario_mod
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


def run_one(text: str, run_dir: Path) -> dict:
    """`fleet up` of one variant (reused when its folder already holds this run, ok)."""
    done = run_dir / "results.json"
    if done.exists() and (run_dir / "scenario.toml").exists() \
            and (run_dir / "scenario.toml").read_text() == text:
        res = json.loads(done.read_text())
        if res.get("status") == "ok":
            return res
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)
    path = run_dir.parent / f"{run_dir.name}.toml"
    path.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "fleet.cli.main", "up", str(path), "--out",
                           str(run_dir), "--quiet"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{run_dir.name}: fleet up exited {proc.returncode}: "
                           f"{proc.stderr[-1500:]}")
    return json.loads(done.read_text())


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
    results = []
    for i, (name, t) in enumerate(variants, 1):
        run_dir = runs / name
        if args.report_only:
            if not (run_dir / "results.json").exists():
                continue
            results.append(json.loads((run_dir / "results.json").read_text()))
            continue
        print(f"[{i}/{len(variants)}] {name} ...", file=sys.stderr, flush=True)
        try:
            res = run_one(t, run_dir)
        except RuntimeError as e:
            print(f"fleet study: {e}", file=sys.stderr)
            return 1
        f = res["living"]
        print(f"  top-1 {f['timeline'][0]['top1_mean']:.3f} -> "
              f"{f['timeline'][-1]['top1_mean']:.3f}, {f['timeline'][-1]['kt_bytes']:,} B, "
              f"{res['wall_seconds']:.0f} s", file=sys.stderr, flush=True)
        results.append(res)
    command = "python -m studies.living.study " + " ".join(argv if argv is not None
                                                        else sys.argv[1:])
    written = write_report(results, Path(args.out), command=command)
    print(f"fleet study: {len(results)} runs; wrote {', '.join(p.name for p in written)} in "
          f"{args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
