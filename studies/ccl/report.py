"""Reports of the CCL science run: results.csv/json, summary.md, difficulty.md and the plots."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path
from statistics import mean
from typing import Any

from fleet.modes.ccl.claims import (
    PAPER_READINGS,
    claims,
    mean_bytes,
    paired,
    per_student,
    stats,
)
from fleet.modes.ccl.report import (
    BYTES_TITLE,
    CSV_COLUMNS,
    claims_table,
    fmt_stat,
    markdown_table,
    mean_sd,
    plot_fig_c,
    read_csv,
    strategy_n_table,
)
from studies.ccl.plots import plot_stages

MAIN = ("default", "rrf-100")
SIGN = {1: "above", -1: "below", 0: "tie"}
GLANCE = {"supported": "yes", "not supported": "no", "tie": "tie", "not run": "not run"}
WORLD_NOTE = ("The world is simulated (the real NCLT campus geometry, simulated appearance and "
              "embedding; docs/world.md): these are numbers about that world, not the paper's.")


def load(out: Path, specs: list, runs: str = "sweep-runs"
         ) -> tuple[list[dict], dict[str, dict], dict[str, dict]]:
    """Rows of every finished run (with level and variant), levels.json and stage_refs.json;
    the runs live in OUT/<runs>/<name>/ (studies.ccl.science.RUNS)."""
    rows, levels, refs = [], {}, {}
    for s in specs:
        d = out / runs / s.name
        if not (d / "stage_refs.json").exists():
            continue
        rows += [{**r, "level": s.level, "variant": s.variant} for r in read_csv(d / "results.csv")]
        levels[s.name] = json.loads((d / "levels.json").read_text())
        refs[s.name] = json.loads((d / "stage_refs.json").read_text())
    return rows, levels, refs


def ref_rows(specs: list, refs: dict[str, dict], level: str, variant: str) -> list[dict]:
    """The stage references of (level, variant), once per (seed, scenario): runs that add N
    values to the same students carry copies of the same references."""
    seen: dict[tuple[int, str], list[dict]] = {}
    for s in specs:
        if (s.level, s.variant) == (level, variant) and s.name in refs:
            for j, xs in refs[s.name].items():
                seen.setdefault((s.seed, j), xs)
    return [x for xs in seen.values() for x in xs]


def select(rows: list[dict], level: str, variant: str) -> list[dict]:
    """The rows of one (level, variant)."""
    return [r for r in rows if r["level"] == level and r["variant"] == variant]


def stage_table(rows: list[dict], refs: list[dict], top: int) -> list[str]:
    """Per stage: known classes, coverage ceiling, joint supervised; each strategy at N=top
    (top-1 and retention), mean ± sd over seeds x scenarios."""
    stages = sorted({r["stage"] for r in rows})
    ref = {s: [x for x in refs if x["stage"] == s] for s in stages}
    body = [["known classes"] + [mean_sd([x["known"] for x in ref[s]]) for s in stages],
            ["**coverage ceiling**"] + [mean_sd([x["coverage"] for x in ref[s]]) for s in stages],
            ["**joint supervised**"] + [mean_sd([x["joint_accuracy"] for x in ref[s]])
                                        for s in stages]]
    strategies = sorted({r["strategy"] for r in rows})
    for key, label in (("accuracy", "top-1"), ("retention", "retention")):
        for strat in strategies:
            cells = []
            for s in stages:
                xs = [float(r[key]) for r in rows
                      if r["strategy"] == strat and r["n"] == top and r["stage"] == s]
                cells.append(mean_sd(xs))
            body.append([f"{strat} {label}"] + cells)
    return markdown_table([f"N = {top}"] + [f"stage {s}" for s in stages], body)


def grid_tables(rows: list[dict], count: int = 3) -> list[str]:
    """The first `count` of: top-1, retention, bytes (strategy x N)."""
    st, ret, byt = stats(rows), stats(rows, "retention"), mean_bytes(rows)
    ns = sorted({n for _, n in st})
    strategies = sorted({s for s, _ in st})
    lines = []
    for title, cell in (
            ("Top-1 after the third teacher", lambda k: fmt_stat(st[k])),
            ("Retention after the third teacher (top-1 on the student's stage-0 classes)",
             lambda k: fmt_stat(ret[k])),
            (BYTES_TITLE, lambda k: f"{byt[k]:.0f}"))[:count]:
        lines += ["", f"### {title}", "",
                  *strategy_n_table({k: cell(k) for k in st}, strategies, ns)]
    return lines


def _what_ran(rows: list[dict]) -> str:
    if not rows:
        return "nothing finished"
    seeds = sorted({r["seed"] for r in rows})
    scen = sorted({r["scenario"] for r in rows})
    ns = sorted({r["n"] for r in rows})
    students = len({(r["seed"], r["scenario"]) for r in rows})  # pairs that ran, not |s|·|j|
    return (f"seeds {seeds} × scenarios j ∈ {scen} ({students} student"
            f"{'s' if students != 1 else ''} per cell), N ∈ {ns}, "
            f"{len({r['strategy'] for r in rows})} strategies")


def per_seed(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Seed -> its runs' conditions and summed wall seconds (runs at the same time overlap:
    the sum is of each run's own wall time, as `wall_seconds` is), the stage references'
    seconds, and the same for the default level alone (`default_level`: with plan `seeds`
    one `fleet up`, the extended sweep of the science issue for that seed)."""
    out: dict[str, dict[str, Any]] = {}
    for r in sorted(runs, key=lambda r: r["seed"]):
        s = out.setdefault(str(r["seed"]), {"conditions": 0, "wall_seconds": 0.0,
                                            "refs_seconds": 0.0,
                                            "default_level": {"conditions": 0,
                                                              "wall_seconds": 0.0}})
        parts = [s] + ([s["default_level"]] if (r["level"], r["variant"]) == MAIN else [])
        for part in parts:
            part["conditions"] += r["conditions"]
            part["wall_seconds"] = round(part["wall_seconds"] + r["wall_seconds"], 1)
        s["refs_seconds"] = round(s["refs_seconds"] + r.get("refs_seconds", 0.0), 1)
    return out


def write_all(out: Path, specs: list, meta: dict[str, Any], *, runs: str,
              knobs: dict[str, dict[str, float]]) -> None:
    """Every report from the runs in OUT/<runs>/; `knobs`: level -> its [world] knobs."""
    rows, levels, refs = load(out, specs, runs)
    _write_csv(rows, out / "results.csv")
    runs = meta["runs"]
    meta.update(seeds=sorted({r["seed"] for r in rows}),
                wall_seconds=round(sum(r["wall_seconds"] for r in runs), 1),
                per_seed=per_seed(runs),
                levels={k: v for k, v in levels.items()}, stage_references=refs)
    (out / "results.json").write_text(json.dumps(meta, indent=1))
    main = select(rows, *MAIN)
    main_refs = ref_rows(specs, refs, *MAIN)
    if main:
        plot_fig_c(main, None, out / "fig_c.png", refs=main_refs)
        plot_stages(main, main_refs, out / "fig_c_stages.png")
    _write_summary(out, specs, meta, rows, levels, main_refs)
    _write_difficulty(out, specs, meta, rows, refs, knobs)


def _write_csv(rows: list[dict], path: Path) -> None:
    cols = ("level", "variant") + CSV_COLUMNS + ("fingerprint",)
    key = lambda r: (r["level"], r["variant"], r["strategy"], r["n"], r["seed"],  # noqa: E731
                     r["scenario"], r["stage"])
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in sorted(rows, key=key):
            w.writerow(r)


def _runs_table(meta: dict) -> list[str]:
    body = [[r["name"], str(r["seed"]), str(r["conditions"]), r["status"],
             f"{r['wall_seconds'] / 60:.1f} min" if r["wall_seconds"] else "-"]
            for r in meta["runs"]]
    return markdown_table(["run (level-input-classes-seed)", "seed", "conditions", "status",
                           "wall"], body)


def _write_summary(out: Path, specs, meta, rows, levels, main_refs) -> None:
    main = select(rows, *MAIN)
    lines = ["# CCL sweep: seeds × strategies × N (default world, 100-class grid, RRF input)",
             "", f"Made by `{meta['command']}` (plan `{meta['plan']}`; docs/ccl.md says what "
             "the plans hold and what ran when). " + WORLD_NOTE, "",
             f"What ran: {_what_ran(main)}. Mean ± sd over seeds × scenarios; top-1 on the "
             "test session 2012-08-04 (every frame, every class).", ""]
    lv = levels.get(next((s.name for s in specs if (s.level, s.variant) == MAIN
                          and s.name in levels), ""), {})
    if lv:
        lines += [f"- |C| = {int(lv['num_classes'])}; chance {lv['chance_uniform']:.3f} "
                  f"(uniform), {lv['chance_majority']:.3f} (majority class)"]
        if "upper_accuracy" in lv:
            lines += [f"- supervised upper bound, every class of all 25 training sessions "
                      f"(seed 0): top-1 {lv['upper_accuracy']:.3f}"]
    if main:
        top = max(r["n"] for r in main)
        lines += ["", "## Per stage: ceilings, accuracy and retention (companion to Fig. C: "
                  "fig_c_stages.png)", "", "Coverage ceiling = share of test frames in classes "
                  "the student knows after the stage; joint supervised = one MLP trained with "
                  "labels on the pooled data of the robots met so far "
                  "(fleet/modes/ccl/ceilings.py); "
                  "retention = top-1 on the test frames of the student's stage-0 classes.", "",
                  *stage_table(main, main_refs, top), "", "## Fig. C (fig_c.png)", ""]
        lines += grid_tables(main)
        lines += ["", "## The paper's claims against this run", "", *claims_table(main)]
        lines += _ours(main)
    for variant, what in (("cpm-100", "model input CPM instead of the k-hot RRF"),
                          ("rrf-64", "today's 64 populated cells instead of the 100-class "
                                     "grid")):
        abl = select(rows, "default", variant)
        if abl:
            cells = {(a["seed"], a["scenario"], a["strategy"], a["n"]) for a in abl}
            ref = [r for r in main if (r["seed"], r["scenario"], r["strategy"], r["n"]) in cells]
            lines += ["", f"## Ablation: {what}", "", f"What ran: {_what_ran(abl)}; beside it "
                      "the same cells of the default run.", ""]
            for name, rs in ((variant, abl), ("rrf-100 (default)", ref)):
                lines += [f"**{name}**", *grid_tables(rs, count=2)[1:], ""]
    lines += ["", "## Runs and wall times", "", *_runs_table(meta), "",
              f"Sum of run wall times: {meta['wall_seconds'] / 60:.1f} min (runs that ran at "
              "the same time overlap in it); per seed: "
              + "; ".join(f"seed {k}: {v['conditions']} conditions, "
                          f"{v['wall_seconds'] / 60:.1f} min, of which the default level "
                          f"{v['default_level']['conditions']} conditions, "
                          f"{v['default_level']['wall_seconds'] / 60:.1f} min"
                          for k, v in meta["per_seed"].items())
              + "; the stage references after the runs (in-process): "
              + f"{sum(v['refs_seconds'] for v in meta['per_seed'].values()) / 60:.1f} min"
              + ". The command's own wall time, per "
              "invocation: " + "; ".join(f"{d['started']}: {d['wall_seconds'] / 60:.1f} min"
                                        for d in meta.get("driver", [])) + "."]
    (out / "summary.md").write_text("\n".join(lines) + "\n")


def _ours(main: list[dict]) -> list[str]:
    ps = per_student(main)
    ns = sorted({n for _, n in ps})
    body = []
    for a, b in (("boundary", "entropy"), ("boundary", "ccrr"), ("ccrr", "entropy")):
        if all((s, n) in ps for s in (a, b) for n in ns):
            cells = [paired(a, b, ps[(a, n)], ps[(b, n)]) for n in ns]
            body.append([f"{a} − {b}"] + [f"{c.mean:+.3f} [{c.lo:+.3f}, {c.hi:+.3f}] "
                                          f"{c.wins}/{c.n} {SIGN[c.sign]}" for c in cells])
    if not body:
        return []
    return ["", "## Ours: the student's prior (boundary) against ccrr and Entropy", "",
            "boundary − ccrr isolates the student information; ccrr − entropy the "
            "class-conditional rank 1 (equal N, equal bytes). Per cell: the mean paired "
            "difference of top-1 after the third teacher [its 95 % t-interval], wins of n "
            "students, and the verdict of the tie rule (claims table).", "",
            *markdown_table(["paired difference of top-1"] + [f"N={n}" for n in ns], body)]


HEADROOM_N = 20  # the criterion's N (docs/world.md "A level with headroom")
HEADROOM_SHARE = 0.9  # the best paper strategy at HEADROOM_N stays below this share of joint


def level_knobs(tables: dict[str, dict[str, Any]]) -> str:
    """`[world] a = 1, b = 2; [learning] c = 3` ("today's world" for none)."""
    return "; ".join(f"[{t}] " + ", ".join(f"{k} = {v}" for k, v in kv.items())
                     for t, kv in tables.items() if kv) or "today's world"


def headroom_of(rows: list[dict], refs: list[dict]) -> dict[str, Any]:
    """What the headroom criterion reads of one level, after the last stage: mean joint
    supervised and coverage ceiling over its students, the best paper strategy (every
    reading) at HEADROOM_N and the best strategy at any N (means over students)."""
    if not rows or not refs:
        return {}
    last = max(x["stage"] for x in refs)
    st = stats(rows)
    paper = {k: v[0] for k, v in st.items() if k[0] in PAPER_READINGS and k[1] == HEADROOM_N}
    best_paper = max(paper.items(), key=lambda kv: kv[1]) if paper else None
    best = max(((k, v[0]) for k, v in st.items()), key=lambda kv: kv[1])
    return {"joint": mean(x["joint_accuracy"] for x in refs if x["stage"] == last),
            "coverage": mean(x["coverage"] for x in refs if x["stage"] == last),
            "best_paper": best_paper, "best": best}


def headroom_row(level: str, h: dict[str, Any], default_joint: dict[str, Any]) -> list[str]:
    """One level's row of the headroom table: the numbers, each criterion, the verdict."""
    if not h:
        return [level] + ["-"] * 8
    bp = h["best_paper"]
    c1 = None if bp is None else bp[1] < HEADROOM_SHARE * h["joint"]
    c2 = h["best"][1] < h["coverage"]
    c3 = None if not default_joint else h["joint"] >= default_joint["joint"]
    yes = {True: "yes", False: "no", None: "not run"}
    ok = [c1, c2, c3]
    return [level, f"{h['joint']:.3f}", f"{h['coverage']:.3f}",
            "not run" if bp is None else f"{bp[0][0]} {bp[1]:.3f} ({bp[1] / h['joint']:.2f})",
            f"{h['best'][0][0]} N={h['best'][0][1]} {h['best'][1]:.3f}",
            *(yes[c] for c in ok),
            "**yes**" if all(c is True for c in ok) else "not run" if None in ok else "no"]


def _write_difficulty(out: Path, specs, meta, rows, refs, LEVELS) -> None:  # noqa: N803
    lines = ["# CCL claims per world difficulty level", "", WORLD_NOTE, "",
             f"Made by `{meta['command']}`. Levels (docs/world.md \"Difficulty\"), chosen from "
             "their physical reading and stage-0 accuracy before any claim was judged, and for "
             "headroom (issue 32) by the criterion of docs/world.md \"A level with headroom\", "
             "written before that level ran (the table below checks it on every level); every "
             "level is reported. The non-default levels run a reduced grid (7 strategies: the "
             "paper's six with Mixup on RR, and boundary; fewer N) — docs/ccl.md.", ""]
    levels = [lv for lv in LEVELS if select(rows, lv, "rrf-100")]
    # Every level is judged on the grid all levels ran (strategies x N), so that a verdict
    # changes with the world, not with the strategies compared; the default level's own full
    # grid is judged in summary.md.
    grids = [({r["strategy"] for r in select(rows, lv, "rrf-100")},
              {r["n"] for r in select(rows, lv, "rrf-100")}) for lv in levels]
    common_s = set.intersection(*[g[0] for g in grids]) if grids else set()
    common_n = set.intersection(*[g[1] for g in grids]) if grids else set()
    lines += [f"Common grid judged at every level: strategies {sorted(common_s)}, N ∈ "
              f"{sorted(common_n)}.", ""]
    default_joint = headroom_of(select(rows, *MAIN), ref_rows(specs, refs, *MAIN))
    lines += ["## Headroom (the criterion of docs/world.md \"A level with headroom\")", "",
              "After the third teacher, means over the students of each level (its own grid): "
              f"(1) the best paper strategy at N = {HEADROOM_N} below "
              f"{HEADROOM_SHARE * 100:.0f} % of the joint supervised accuracy; (2) no strategy "
              "at any N at the coverage ceiling; (3) joint supervised at least the default "
              "level's.", "",
              *markdown_table(
                  ["level", "joint supervised", "coverage ceiling",
                   f"best paper strategy at N = {HEADROOM_N} (share of joint)",
                   "best strategy, any N", "(1)", "(2)", "(3)", "headroom"],
                  [headroom_row(lv, headroom_of(select(rows, lv, "rrf-100"),
                                                ref_rows(specs, refs, lv, "rrf-100")),
                                default_joint)
                   for lv in levels]), ""]
    matrix: dict[str, dict[str, str]] = defaultdict(dict)
    for lv in levels:
        rs = [r for r in select(rows, lv, "rrf-100")
              if r["strategy"] in common_s and r["n"] in common_n]
        knobs = level_knobs(LEVELS[lv])
        rf = ref_rows(specs, refs, lv, "rrf-100")
        top = max(r["n"] for r in rs)
        lines += [f"## Level `{lv}` ({knobs})", "", f"What ran: {_what_ran(rs)}.", "",
                  *stage_table([r for r in rs if r["strategy"] in ("rr", "entropy", "replay",
                                                                   "boundary")], rf, top),
                  "", *claims_table(rs), ""]
        for t, _, v, _ in claims(rs):
            matrix[t][lv] = GLANCE[v]
    lines += ["## Verdicts at a glance (supported?)", "",
              *markdown_table(["claim"] + levels,
                              [[t] + [m.get(lv, "-") for lv in levels]
                               for t, m in matrix.items()])]
    (out / "difficulty.md").write_text("\n".join(lines) + "\n")
