"""The CCL science run (issue 17): every seed x difficulty level x ablation through `fleet up`.

    python -m studies.ccl.science --out docs/results/ccl [--plan seeds|full|reduced|smoke]
        [--jobs N | --scheduler tcp://HOST:PORT] [--strategies margin,rr,entropy]

Each run is one `fleet up` of a scenario derived from scenarios/paper_ccl.toml (its own seed,
world level and model input), then its per-stage references (fleet.modes.ccl.ceilings, two
processes: studies.ccl.refs): one task of the studies' engine (studies.engine: an embedded
local cluster of `--jobs` workers, or `--scheduler`). The files the reports read come back
through the engine into OUT/sweep-runs/<name>/ (KEPT; the robots' logs and MCAPs stay in the
worker's scratch directory, removed after the run); a run whose folder is complete is kept
(resume). Plan `seeds` (the default) runs one `fleet up` per level, variant and seed (14 runs,
each keeps both cores of a worker busy with two scenario fleets); `full` and `reduced` are the
42 smaller runs of the results of 2026-12-15; `smoke` is 4 small runs (a 64-unit MLP, one
scenario) for the tests and for trying a cluster. Then the reports (studies.ccl.report):
results.csv, results.json, summary.md, plots, difficulty.md.
`--report-only` rebuilds the reports from the runs present. `--strategies` runs every run of
the plan with these query strategies instead of its own (built-in or installed plugins,
docs/extending.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from fleet.scenario.ids import known_strategy
from studies import engine

BASE = Path(__file__).resolve().parents[2] / "scenarios" / "paper_ccl.toml"
ALL = ["us", "rr", "entropy", "replay", "prior", "prior-rr", "prior-entropy", "mixup-rr",
       "mixup-entropy", "boundary", "ccrr"]
PAPERS = ["us", "rr", "entropy", "replay", "prior", "mixup-rr", "boundary"]  # every claim's needs
ABLATION = ["rr", "entropy", "replay", "boundary"]
FULL_N = [1, 2, 5, 10, 20, 50, 100]
SEEDS = [0, 1, 2]
RUNS = "sweep-runs"  # OUT/<RUNS>/<run name>/: one fleet up each (not `runs/`, git-ignored)

# Difficulty levels (docs/world.md "Difficulty"): chosen from their physical reading and the
# stage-0 accuracy they give, before any claim was looked at; every level is reported. Each
# level is scenario tables -> the knobs it sets ([world], [learning]).
LEVELS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {},  # today's world
    "medium": {"world": {"nuisance_scale": 1.5, "embed_label_noise": 0.3,
                         "route_region": 0.6}},
    "hard": {"world": {"nuisance_scale": 2.0, "embed_label_noise": 0.5, "route_region": 0.4}},
    # Headroom (issue 32, docs/world.md "A level with headroom": its criterion, written first,
    # and the checks): each robot knows 30 of the 54-61 classes its session drives through
    # instead of the paper's 10, with a weaker embedding (40 % of the embedding session's
    # frames given a random place label); appearance and routes are today's.
    "headroom": {"learning": {"classes_per_robot": 30}, "world": {"embed_label_noise": 0.4}},
}
SEEDS_LEVELS = ("medium", "hard", "headroom")  # plan seeds: on the levels' grid, beside default
# Ablations on the default level: the model input (CPM instead of the k-hot RRF) and today's
# 64 populated grid cells instead of the full 10 x 10 = 100-class grid.
VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "rrf-100": {},
    "cpm-100": {"learning": {"input_repr": "cpm"}},
    "rrf-64": {"world": {"grid_classes": "populated"}},
}


@dataclass(frozen=True)
class RunSpec:
    """One `fleet up`: a level, a variant, a seed, and its grid of conditions."""

    level: str
    variant: str
    seed: int
    strategies: list[str]
    n: list[int]
    scenarios: list[int]
    upper_bound: bool = False
    part: str = ""  # names a run that adds N values to cells another run has (full plan)
    hidden: int | None = None  # the MLP's hidden units instead of the paper's (plan smoke)
    teachers: int | None = None  # teachers met instead of the paper's three (plan smoke)

    @property
    def name(self) -> str:
        j = "" if self.scenarios in ([0], list(range(6))) else "-j" + "".join(
            map(str, self.scenarios))
        return f"{self.level}-{self.variant}-s{self.seed}{j}{self.part}"

    @property
    def conditions(self) -> int:
        return len(self.strategies) * len(self.n) * len(self.scenarios)


def _n_tag(ns: list[int]) -> str:
    return "-n" + "_".join(map(str, ns))


def plan(kind: str) -> list[RunSpec]:
    """The runs, most important first (a cut-short plan keeps its head).

    reduced (what fit the shared 2-core machine first, docs/ccl.md): scenarios j = 0, 1 and
    fewer N. full: the reduced runs plus the runs that complete them to every strategy x N in
    FULL_N x scenarios 0..5 x 3 seeds on the default level, N in {1, 5, 20, 100} on the other
    levels and {5, 20, 100} for the ablations (seed 0). No condition is in two runs, so the
    full plan resumes from the reduced one and runs nothing twice.
    """
    if kind == "seeds":
        return plan_seeds()
    if kind == "smoke":
        return plan_smoke()
    if kind not in ("full", "reduced"):
        raise ValueError(f"unknown plan {kind!r}; expected seeds, full, reduced or smoke")
    n_main, n_lvl, n_abl = [1, 5, 20, 100], [1, 20], [5, 100]
    runs: list[RunSpec] = []
    for seed in SEEDS:
        runs.append(RunSpec("default", "rrf-100", seed, ALL, n_main, [0], upper_bound=seed == 0))
        runs += [RunSpec(lv, "rrf-100", seed, PAPERS, n_lvl, [0]) for lv in ("medium", "hard")]
    runs += [RunSpec("default", v, 0, ABLATION, n_abl, [0]) for v in ("cpm-100", "rrf-64")]
    # then a second scenario (j = 1): the default level, then the others
    runs += [RunSpec("default", "rrf-100", seed, ALL, n_main, [1]) for seed in SEEDS]
    runs += [RunSpec(lv, "rrf-100", seed, PAPERS, n_lvl, [1]) for seed in SEEDS
             for lv in ("medium", "hard")]
    if kind == "reduced":
        return runs
    rest, lvl_all, abl_all = sorted(set(FULL_N) - set(n_main)), [1, 5, 20, 100], [5, 20, 100]
    for seed in SEEDS:  # the default level first: every N, then every scenario
        runs.append(RunSpec("default", "rrf-100", seed, ALL, rest, [0, 1], part=_n_tag(rest)))
    runs += [RunSpec("default", "rrf-100", seed, ALL, FULL_N, [2, 3, 4, 5]) for seed in SEEDS]
    more = sorted(set(lvl_all) - set(n_lvl))
    for seed in SEEDS:
        for lv in ("medium", "hard"):
            runs.append(RunSpec(lv, "rrf-100", seed, PAPERS, more, [0, 1], part=_n_tag(more)))
            runs.append(RunSpec(lv, "rrf-100", seed, PAPERS, lvl_all, [2, 3, 4, 5]))
    more = sorted(set(abl_all) - set(n_abl))
    for v in ("cpm-100", "rrf-64"):
        runs.append(RunSpec("default", v, 0, ABLATION, more, [0], part=_n_tag(more)))
        runs.append(RunSpec("default", v, 0, ABLATION, abl_all, [1, 2, 3, 4, 5]))
    return runs


def plan_seeds() -> list[RunSpec]:
    """The full plan's 2,538 conditions as one `fleet up` per (level, variant, seed), each on
    its whole grid, and the `headroom` level (issue 32) on the levels' grid: 3,042
    conditions in 14 runs. The default level of a seed is then the extended sweep of the
    science issue (scenarios/paper_ccl.toml with that seed) and its wall time the time per
    seed; every scenario's stage-0 models are trained once, every robot process started
    once."""
    every = list(range(6))
    runs: list[RunSpec] = []
    for seed in SEEDS:
        runs.append(RunSpec("default", "rrf-100", seed, ALL, FULL_N, every,
                            upper_bound=seed == 0, part="-all"))
        runs += [RunSpec(lv, "rrf-100", seed, PAPERS, [1, 5, 20, 100], every, part="-all")
                 for lv in SEEDS_LEVELS]
    runs += [RunSpec("default", v, 0, ABLATION, [5, 20, 100], every, part="-all")
             for v in ("cpm-100", "rrf-64")]
    return runs


def plan_smoke() -> list[RunSpec]:
    """Four small runs (seeds 0-3; RR and Entropy at N = 2 on scenario 0; a 64-unit MLP; one
    teacher, so two robots): each well under a minute on 2 cores, for the tests and for
    trying a cluster."""
    return [RunSpec("default", "rrf-100", seed, ["rr", "entropy"], [2], [0], part="-smoke",
                    hidden=64, teachers=1) for seed in range(4)]


PLANS = ("seeds", "full", "reduced", "smoke")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def scenario_text(spec: RunSpec) -> str:
    """The paper scenario with this run's seed, sweep grid, world level and variant."""
    base = tomllib.loads(BASE.read_text())
    base["name"] = f"ccl-{spec.name}"
    base["seed"] = spec.seed
    base["sweep"].update(strategies=spec.strategies, n=spec.n, scenarios=spec.scenarios,
                         upper_bound=spec.upper_bound,
                         parallel=min(2, len(spec.scenarios)))
    for table, values in [*LEVELS[spec.level].items(), *VARIANTS[spec.variant].items()]:
        base.setdefault(table, {}).update(values)
    if spec.hidden is not None:
        base["learning"]["hidden"] = spec.hidden
    if spec.teachers is not None:
        base["ccl"]["teachers"] = spec.teachers
    lines = [f"# generated by studies.ccl.science: level {spec.level}, variant {spec.variant}"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in base.items() if not isinstance(v, dict)]
    for k, v in base.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{a} = {_toml_value(b)}" for a, b in v.items()]
    return "\n".join(lines) + "\n"


@dataclass
class RunRecord:
    name: str
    level: str
    variant: str
    seed: int
    conditions: int
    status: str = "pending"
    wall_seconds: float = 0.0
    refs_seconds: float = 0.0  # the stage references after the run (in-process, not the fleet)
    extra: dict[str, Any] = field(default_factory=dict)


KEPT = ("levels.json", "results.csv", "results.json", "scenario.toml", "stage_refs.json")


def run_task(ctx: engine.RunContext, name: str, text: str, scenarios: list[int],
             known: dict[str, Any]) -> dict[str, bytes]:
    """One run on an engine worker: `fleet up` of this scenario text in the scratch
    directory, then the stage references it does not know yet (`known`: scenario -> rows, from
    sibling runs); the files the reports read (KEPT) come back."""
    out, toml = ctx.fleet_up(name, text), ctx.scratch / f"{name}.toml"
    todo = [j for j in scenarios if str(j) not in known]
    refs = dict(known)
    if todo:
        t0 = time.monotonic()
        refs.update(references(ctx, toml, todo))
        ctx.record["refs_seconds"] = round(time.monotonic() - t0, 1)
    (out / "stage_refs.json").write_text(json.dumps({str(j): refs[str(j)] for j in scenarios}))
    return kept_files(out)


def references(ctx: engine.RunContext, toml: Path, scenarios: list[int]) -> dict[str, Any]:
    """The stage references of these scenarios, in two processes of their own (every other
    scenario each: studies.ccl.refs), one if there is one scenario."""
    parts = [p for p in (scenarios[0::2], scenarios[1::2]) if p]
    cmds = [([sys.executable, "-m", "studies.ccl.refs", str(toml), f"refs{i}.json",
              *map(str, part)], f"refs{i}.log") for i, part in enumerate(parts)]
    ctx.run_all(cmds)
    out: dict[str, Any] = {}
    for i in range(len(parts)):
        out.update(json.loads((ctx.scratch / f"refs{i}.json").read_text()))
    return {str(j): out[str(j)] for j in scenarios}


def kept_files(run_dir: Path) -> dict[str, bytes]:
    """What the reports read of a finished run folder (KEPT), by name: what a run brings back
    through the engine (the robots' logs and MCAPs, the fleet's recording, its plot and
    summary stay behind). FileNotFoundError if the run did not finish."""
    missing = [f for f in KEPT if not (run_dir / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{run_dir.name} is not a finished run (it lacks "
                                f"{', '.join(missing)})")
    return {f: (run_dir / f).read_bytes() for f in KEPT}


def finished(run_dir: Path) -> bool:
    """A run folder the reports can read (written by the engine, or by an earlier version
    of this study): a later plan skips it."""
    return all((run_dir / f).is_file() for f in KEPT)


def task(spec: RunSpec, runs_dir: Path) -> engine.Task:
    """The engine task of one run, with the stage references its siblings already have."""
    return engine.Task(spec.name, run_task, (spec.name, scenario_text(spec), spec.scenarios,
                                             sibling_refs(spec, runs_dir)),
                       runs_dir / spec.name, done=finished)


def _seconds(path: Path) -> float:
    """A run's recorded seconds (OUT/sweep-runs/<name>.wall or .refs); 0.0 if not recorded."""
    return float(path.read_text()) if path.exists() else 0.0


def record(spec: RunSpec, runs_dir: Path) -> RunRecord:
    """What the reports say of one run: done or not, and its seconds (from the engine's record
    in its folder, or the .wall and .refs files of an earlier version of this study)."""
    d = runs_dir / spec.name
    rec = RunRecord(spec.name, spec.level, spec.variant, spec.seed, spec.conditions,
                    "ok" if finished(d) else "not run")
    eng = json.loads((d / engine.RECORD).read_text()) if (d / engine.RECORD).is_file() else {}
    rec.wall_seconds = eng.get("wall_seconds") or _seconds(runs_dir / f"{spec.name}.wall")
    rec.refs_seconds = eng.get("refs_seconds") or _seconds(runs_dir / f"{spec.name}.refs")
    return rec


def sibling_refs(spec: RunSpec, runs_dir: Path) -> dict[str, Any]:
    """Stage references (scenario -> rows) already computed for this level, variant, seed."""
    found: dict[str, Any] = {}
    prefix = f"{spec.level}-{spec.variant}-s{spec.seed}"
    for f in sorted(runs_dir.glob(f"{prefix}*/stage_refs.json")):
        name = f.parent.name
        if name == prefix or name.startswith(prefix + "-"):
            found.update({str(k): v for k, v in json.loads(f.read_text()).items()})
    return found


def _strategies(text: str) -> list[str]:
    """`margin,rr,entropy` -> the names, each a strategy built in or installed here."""
    names = [t.strip() for t in text.split(",")]
    if not all(names) or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError("a comma-separated list of distinct strategy names")
    try:
        return [known_strategy(n) for n in names]
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def with_strategies(specs: list[RunSpec], strategies: list[str]) -> list[RunSpec]:
    """The plan's runs with `strategies` instead of their own, each named apart (`-st` and a
    digest of the names: a resumed plan never takes a run of other strategies for its own);
    runs that then coincide become one."""
    tag = "-st" + hashlib.blake2b(",".join(strategies).encode(), digest_size=3).hexdigest()
    out: list[RunSpec] = []
    for s in specs:
        r = replace(s, strategies=list(strategies), part=s.part + tag)
        if r not in out:
            out.append(r)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.ccl.science", description=__doc__)
    ap.add_argument("--out", default="docs/results/ccl")
    ap.add_argument("--plan", choices=PLANS, default="seeds",
                    help="seeds (default): 14 runs, one per level, variant and seed; full and "
                    "reduced: the 42 smaller runs of the results of 2026-12-15; smoke: 4 small "
                    "runs")
    engine.add_arguments(ap, jobs_help="worker processes of the embedded local cluster, one "
                         "run each at a time (default: 1 for plan seeds, whose runs keep both "
                         "cores busy; 2 for the smaller runs of the other plans)")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--strategies", type=_strategies, default=None, metavar="A,B,...",
                    help="run every run of the plan with these query strategies (built-in or "
                    "installed plugins) instead of its own")
    args = ap.parse_args(argv)
    if args.jobs is None:
        args.jobs = 1 if args.plan == "seeds" else 2
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    out = Path(args.out)
    runs_dir = out / RUNS
    runs_dir.mkdir(parents=True, exist_ok=True)
    specs = plan(args.plan)
    if args.strategies is not None:
        specs = with_strategies(specs, args.strategies)
    t0, started = time.monotonic(), time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    failed: list[engine.Outcome] = []
    if not args.report_only:
        outcomes = engine.run_plan_cli([task(s, runs_dir) for s in specs],
                                       prog="studies.ccl.science", scheduler=args.scheduler,
                                       jobs=args.jobs, title=f"ccl-{args.plan}")
        if isinstance(outcomes, int):
            return outcomes
        failed = [o for o in outcomes if o.status != "ok" and o.status != "skipped"]
        sessions = runs_dir / "driver.json"  # every invocation that ran runs, appended
        past = json.loads(sessions.read_text()) if sessions.exists() else []
        past.append({"started": started, "wall_seconds": round(time.monotonic() - t0, 1),
                     "plan": args.plan, "jobs": args.jobs,
                     "scheduler": args.scheduler or "local"})
        sessions.write_text(json.dumps(past, indent=1))
    records = [record(s, runs_dir) for s in specs]
    for o in failed:
        r = next(r for r in records if r.name == o.name)
        r.status, r.extra = o.status, {"error": o.error, "log_tail": o.log_tail}
    drv = runs_dir / "driver.json"
    meta = {"command": f"python -m studies.ccl.science --out {args.out} --plan {args.plan}",
            "plan": args.plan, "runs": [asdict(r) for r in records],
            "driver": json.loads(drv.read_text()) if drv.exists() else []}
    # Imported late: the reports may change while a sweep runs.
    from studies.ccl import report as ccl_science_report

    ccl_science_report.write_all(out, specs, meta, runs=RUNS, knobs=LEVELS)
    print(f"wrote results.csv, results.json, summary.md, difficulty.md and plots in {out}")
    if failed:
        print("\n".join(engine.summary_lines(failed)), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
