"""The CCL science run (issue 17): every seed x difficulty level x ablation through `fleet up`.

    python -m studies.ccl.science --out docs/results/ccl [--plan seeds|full|reduced] [--prune]

Each run is one `fleet up` of a scenario derived from scenarios/paper_ccl.toml (its own seed,
world level and model input), into OUT/sweep-runs/<name>/; a run whose results.csv exists is kept
(resume). Plan `seeds` (the default) runs one `fleet up` per level, variant and seed (11 runs,
one at a time: each keeps both cores busy with two scenario fleets); `full` and `reduced` are
the 42 smaller runs of the results of 2026-12-15. After each run its per-stage references
(fleet.modes.ccl.ceilings, two scenarios at a time), then the reports (studies.ccl.report):
results.csv, results.json, summary.md, plots, difficulty.md.
`--report-only` rebuilds the reports from the runs present.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

BASE = Path(__file__).resolve().parents[2] / "scenarios" / "paper_ccl.toml"
ALL = ["us", "rr", "entropy", "replay", "prior", "prior-rr", "prior-entropy", "mixup-rr",
       "mixup-entropy", "boundary", "ccrr"]
PAPERS = ["us", "rr", "entropy", "replay", "prior", "mixup-rr", "boundary"]  # every claim's needs
ABLATION = ["rr", "entropy", "replay", "boundary"]
FULL_N = [1, 2, 5, 10, 20, 50, 100]
SEEDS = [0, 1, 2]
RUNS = "sweep-runs"  # OUT/<RUNS>/<run name>/: one fleet up each (not `runs/`, git-ignored)

# Difficulty levels (docs/world.md "Difficulty"): chosen from their physical reading and the
# stage-0 accuracy they give, before any claim was looked at; every level is reported.
LEVELS: dict[str, dict[str, float]] = {
    "default": {},  # today's world
    "medium": {"nuisance_scale": 1.5, "embed_label_noise": 0.3, "route_region": 0.6},
    "hard": {"nuisance_scale": 2.0, "embed_label_noise": 0.5, "route_region": 0.4},
}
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
    if kind not in ("full", "reduced"):
        raise ValueError(f"unknown plan {kind!r}; expected seeds, full or reduced")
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
    its whole grid: the default level of a seed is then the extended sweep of the science
    issue (scenarios/paper_ccl.toml with that seed) and its wall time the time per seed; every
    scenario's stage-0 models are trained once, every robot process started once."""
    every = list(range(6))
    runs: list[RunSpec] = []
    for seed in SEEDS:
        runs.append(RunSpec("default", "rrf-100", seed, ALL, FULL_N, every,
                            upper_bound=seed == 0, part="-all"))
        runs += [RunSpec(lv, "rrf-100", seed, PAPERS, [1, 5, 20, 100], every, part="-all")
                 for lv in ("medium", "hard")]
    runs += [RunSpec("default", v, 0, ABLATION, [5, 20, 100], every, part="-all")
             for v in ("cpm-100", "rrf-64")]
    return runs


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
    base.setdefault("world", {}).update(LEVELS[spec.level])
    for table, values in VARIANTS[spec.variant].items():
        base.setdefault(table, {}).update(values)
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


def execute(spec: RunSpec, runs_dir: Path, prune_logs: bool = False) -> RunRecord:
    """`fleet up` one run (skipped if its results.csv exists), then its stage references."""
    rec = RunRecord(spec.name, spec.level, spec.variant, spec.seed, spec.conditions)
    out = runs_dir / spec.name
    toml = runs_dir / f"{spec.name}.toml"
    toml.write_text(scenario_text(spec))
    if not (out / "results.csv").exists():
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "fleet.cli.main", "up", str(toml), "--out",
                               str(out), "--quiet", "--force"], check=False)
        rec.wall_seconds = round(time.monotonic() - t0, 1)
        (runs_dir / f"{spec.name}.wall").write_text(f"{rec.wall_seconds}\n")
        if proc.returncode != 0 or not (out / "results.csv").exists():
            rec.status = f"failed (exit {proc.returncode})"
            return rec
    rec.wall_seconds = _seconds(runs_dir / f"{spec.name}.wall") or rec.wall_seconds
    refs = out / "stage_refs.json"
    if not refs.exists():
        # The references depend on (level, variant, seed, scenario), not on N: reuse what a
        # sibling run computed, train only the missing ones.
        known = sibling_refs(spec, runs_dir)
        todo = [j for j in spec.scenarios if str(j) not in known]
        if todo:
            t0 = time.monotonic()
            known.update(references(toml, todo))
            (runs_dir / f"{spec.name}.refs").write_text(f"{time.monotonic() - t0:.1f}\n")
        refs.write_text(json.dumps({str(j): known[str(j)] for j in spec.scenarios}))
    rec.refs_seconds = _seconds(runs_dir / f"{spec.name}.refs")
    if prune_logs:
        prune(out)
    rec.status = "ok"
    return rec


KEPT = ("levels.json", "results.csv", "results.json", "scenario.toml", "stage_refs.json")


def prune(run_dir: Path) -> list[str]:
    """Delete what a finished run folder holds beyond the files the reports read (KEPT): the
    robots' logs and MCAPs, the fleet's recording, its plot and summary. For committing a
    sweep (docs/results/ccl keeps only these); returns the names removed."""
    import shutil

    if not all((run_dir / f).exists() for f in KEPT):
        raise FileNotFoundError(f"{run_dir} is not a finished run (it lacks one of {KEPT})")
    gone = []
    for f in sorted(run_dir.iterdir()):
        if f.name not in KEPT:
            if f.is_dir():
                shutil.rmtree(f)
            else:
                f.unlink()
            gone.append(f.name)
    return gone


def _references_of(toml: str, scenarios: list[int]) -> dict[str, Any]:
    from fleet.modes.ccl.ceilings import stage_references
    from fleet.scenario import parse

    sc = parse(Path(toml).read_text(), toml)
    return stage_references(sc.world, sc.learning, sc.seed, scenarios, sc.ccl.teachers)


def references(toml: Path, scenarios: list[int]) -> dict[str, Any]:
    """The stage references of these scenarios, in two processes of their own (every other
    scenario each, so each builds the world once; each scenario's references are computed on
    their own, so the split changes no value; training is single-threaded, so one process
    would leave a core idle)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if len(scenarios) == 1:
        return _references_of(str(toml), scenarios)
    out: dict[str, Any] = {}
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        for part in pool.map(_references_of, [str(toml)] * 2, [scenarios[0::2], scenarios[1::2]]):
            out.update(part)
    return {str(j): out[str(j)] for j in scenarios}


def _seconds(path: Path) -> float:
    """A run's recorded seconds (OUT/sweep-runs/<name>.wall or .refs); 0.0 if not recorded."""
    return float(path.read_text()) if path.exists() else 0.0


def sibling_refs(spec: RunSpec, runs_dir: Path) -> dict[str, Any]:
    """Stage references (scenario -> rows) already computed for this level, variant, seed."""
    found: dict[str, Any] = {}
    prefix = f"{spec.level}-{spec.variant}-s{spec.seed}"
    for f in sorted(runs_dir.glob(f"{prefix}*/stage_refs.json")):
        name = f.parent.name
        if name == prefix or name.startswith(prefix + "-"):
            found.update({str(k): v for k, v in json.loads(f.read_text()).items()})
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.ccl.science", description=__doc__)
    ap.add_argument("--out", default="docs/results/ccl")
    ap.add_argument("--plan", choices=["seeds", "full", "reduced"], default="seeds",
                    help="seeds (default): 11 runs, one per level, variant and seed; full and "
                    "reduced: the 42 smaller runs of the results of 2026-12-15")
    ap.add_argument("--jobs", type=int, default=None,
                    help="runs at the same time (default: 1 for plan seeds, whose runs keep "
                    "both cores busy; 2 for the smaller runs of the other plans)")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--prune", action="store_true",
                    help="keep only the files the reports read in each finished run folder "
                    "(drops the robots' logs and MCAPs: for committing a sweep)")
    ap.add_argument("--only", nargs="+", metavar="RUN",
                    help="run only these runs of the plan (by name, e.g. default-rrf-100-s0-all)")
    args = ap.parse_args(argv)
    if args.jobs is None:
        args.jobs = 1 if args.plan == "seeds" else 2
    out = Path(args.out)
    runs_dir = out / RUNS
    runs_dir.mkdir(parents=True, exist_ok=True)
    specs = plan(args.plan)
    if args.only:
        unknown = sorted(set(args.only) - {s.name for s in specs})
        if unknown:
            ap.error(f"no run {', '.join(unknown)} in plan {args.plan}; its runs: "
                     + ", ".join(s.name for s in specs))
        specs = [s for s in specs if s.name in args.only]
    t0, started = time.monotonic(), time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    if args.report_only:
        records = [RunRecord(s.name, s.level, s.variant, s.seed, s.conditions,
                             "ok" if (runs_dir / s.name / "stage_refs.json").exists()
                             else "not run") for s in specs]
        for r in records:
            r.wall_seconds = _seconds(runs_dir / f"{r.name}.wall")
            r.refs_seconds = _seconds(runs_dir / f"{r.name}.refs")
    else:
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            records = list(pool.map(lambda s: execute(s, runs_dir, args.prune), specs))
        sessions = runs_dir / "driver.json"  # every invocation that ran runs, appended
        past = json.loads(sessions.read_text()) if sessions.exists() else []
        past.append({"started": started, "wall_seconds": round(time.monotonic() - t0, 1),
                     "plan": args.plan, "jobs": args.jobs})
        sessions.write_text(json.dumps(past, indent=1))
    drv = runs_dir / "driver.json"
    meta = {"command": f"python -m studies.ccl.science --out {args.out} --plan {args.plan}",
            "plan": args.plan, "runs": [asdict(r) for r in records],
            "driver": json.loads(drv.read_text()) if drv.exists() else []}
    # Imported late: the reports may change while a sweep runs.
    from studies.ccl import report as ccl_science_report

    ccl_science_report.write_all(out, specs, meta, runs=RUNS, knobs=LEVELS)
    print(f"wrote results.csv, results.json, summary.md, difficulty.md and plots in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
