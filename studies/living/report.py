"""The living-fleet study's report: accuracy against virtual time and against bytes per policy
and strategy (mean ± sd over seeds), who learned from whom, a table at equal total bytes."""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

from fleet.modes.living.plots import _plt, learned_graph
from fleet.run.results import code_commit

Key = tuple[int, str, str, str]  # (robots, policy, strategy, learner)


def _ms(v: list[float]) -> tuple[float, float]:
    return (statistics.fmean(v), statistics.stdev(v) if len(v) > 1 else 0.0) if v else (
        math.nan, math.nan)


def at_bytes(timeline: list[dict[str, Any]], budget: float) -> tuple[float, bool]:
    """Fleet mean top-1 once the fleet had spent at most `budget` KT bytes (the last tick
    within it); False: the run never spent that much (its final value is returned)."""
    within = [p for p in timeline if p["kt_bytes"] <= budget]
    point = within[-1] if within else timeline[0]
    return point["top1_mean"], timeline[-1]["kt_bytes"] >= budget


def budgets(results: list[dict[str, Any]]) -> list[float]:
    """The least any run spent, then every decade above it up to the most any run spent."""
    finals = [r["living"]["timeline"][-1]["kt_bytes"] for r in results]
    lo, hi = max(1.0, float(min(finals))), float(max(finals))
    out = [lo]
    while out[-1] * 10 <= hi:
        out.append(out[-1] * 10)
    return out


def learner(f: dict[str, Any]) -> str:
    """How the run's robots kept what they learnt: `paper`, or `memory` with what is off."""
    name = f.get("learner", "paper")
    if name != "memory":
        return name
    off = [k for k in ("anchor", "provenance") if not f.get(k, True)]
    return "memory" + "".join(f" -{k}" for k in off)


def key(r: dict[str, Any]) -> Key:
    f = r["living"]
    return (f["robots_planned"], f["policy"], f["strategy"], learner(f))


def _ref(r: dict[str, Any], *path: str) -> float:
    v: Any = r["living"].get("references", {})
    for p in path:
        v = v.get(p) if isinstance(v, dict) else None
    return float(v) if v is not None else math.nan


def _grouped(results: list[dict[str, Any]]) -> dict[Key, list[dict[str, Any]]]:
    g: dict[Key, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        g[key(r)].append(r)
    for v in g.values():
        v.sort(key=lambda r: r["seed"])
    return dict(sorted(g.items()))


def _plots(groups: dict[Key, list[dict[str, Any]]], out: Path) -> list[Path]:
    plt = _plt()
    strategies = sorted({(n, s) for n, _, s, _ in groups})
    colours = {"traveller": "tab:orange", "gossip": "tab:red", "novelty": "tab:green"}
    styles = ["-", "--", ":", "-."]
    learners = sorted({lr for *_, lr in groups})
    fig, axes = plt.subplots(2, len(strategies), figsize=(6 * len(strategies), 8),
                             squeeze=False)
    for (robots, policy, strategy, lrn), runs in groups.items():
        col = strategies.index((robots, strategy))
        c = colours.get(policy)
        ls = styles[learners.index(lrn) % len(styles)]
        label = f"{policy}, {lrn}"
        ticks = min(len(r["living"]["timeline"]) for r in runs)
        t = [runs[0]["living"]["timeline"][i]["t_s"] / 60 for i in range(ticks)]
        per = [[r["living"]["timeline"][i]["top1_mean"] for r in runs] for i in range(ticks)]
        mu = [statistics.fmean(v) for v in per]
        sd = [statistics.stdev(v) if len(v) > 1 else 0.0 for v in per]
        ax = axes[0][col]
        ax.plot(t, mu, color=c, ls=ls, label=f"{label} ({len(runs)} seeds)")
        ax.fill_between(t, [a - s for a, s in zip(mu, sd, strict=True)],
                        [a + s for a, s in zip(mu, sd, strict=True)], color=c, alpha=0.15)
        ax = axes[1][col]
        for k, r in enumerate(runs):
            tl = r["living"]["timeline"]
            ax.plot([max(1, p["kt_bytes"]) for p in tl], [p["top1_mean"] for p in tl],
                    color=c, ls=ls, alpha=0.8, lw=1.2, label=label if k == 0 else None)
        pooled = [_ref(r, "pooled_top1") for r in runs]
        if not any(math.isnan(v) for v in pooled):
            for ax in (axes[0][col], axes[1][col]):
                ax.axhline(statistics.fmean(pooled), color="black", lw=0.8, ls=":")
    for col, (robots, strategy) in enumerate(strategies):
        axes[0][col].set(title=f"{robots} robots, strategy {strategy} (dotted: pooled "
                         "ceiling)", xlabel="virtual time (min)",
                         ylabel="fleet top-1, mean over robots (band: sd over seeds)")
        axes[1][col].set(xscale="log", xlabel="cumulative knowledge-transfer bytes of the fleet",
                         ylabel="fleet top-1 (one line per seed)")
        for ax in (axes[0][col], axes[1][col]):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    p1 = out / "fleet_accuracy.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    small = {k: v for k, v in groups.items() if k[0] == min(n for n, *_ in groups)}
    panels = sorted(small)
    cols = 3
    rows_n = max(1, math.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows_n, cols, figsize=(5 * cols, 5 * rows_n), squeeze=False)
    for i, k in enumerate(panels):
        runs = small[k]
        learned_graph(axes[i // cols][i % cols], runs[0]["living"],
                      f"{k[1]} / {k[2]} / {k[3]}, seed {runs[0]['seed']}")
    for j in range(len(panels), rows_n * cols):
        axes[j // cols][j % cols].axis("off")
    fig.tight_layout()
    p2 = out / "learned_from.png"
    fig.savefig(p2, dpi=100)
    plt.close(fig)
    return [p1, p2]


def write_report(results: list[dict[str, Any]], out: Path, *, command: str) -> list[Path]:
    commit = code_commit()  # before this report changes any file of the checkout
    out.mkdir(parents=True, exist_ok=True)
    if not results:
        return []
    groups = _grouped(results)
    levels = budgets(results)
    rows = []
    for r in results:
        f = r["living"]
        tl = f["timeline"]
        row = {"policy": f["policy"], "strategy": f["strategy"], "learner": learner(f),
               "seed": r["seed"], "robots": len(r["robots"]), "duration_s": f["duration_s"],
               "top1_start": tl[0]["top1_mean"], "top1_end": tl[-1]["top1_mean"],
               "top1_end_sd_robots": tl[-1]["top1_sd"], "macro_end": tl[-1]["macro_mean"],
               "kt_bytes": tl[-1]["kt_bytes"], "encounters": f["counts"]["encounters"],
               "exchanges": f["counts"]["exchanges"],
               "learned": f["counts"]["exchange_outcomes"].get("learned", 0),
               "classes_end_mean": statistics.fmean(tl[-1]["classes_known"].values()),
               "peak_to_end_drop": _ref(r, "peak_to_end_drop"),
               "floor_top1": _ref(r, "floor_top1"), "pooled_top1": _ref(r, "pooled_top1"),
               "contact_top1": _ref(r, "contact_top1_mean"),
               "of_pooled": _ref(r, "fractions", "of_pooled"),
               "of_contact": _ref(r, "fractions", "of_contact"),
               "raw_rows_bytes": _ref(r, "raw_rows_bytes"),
               "wall_s": r["wall_seconds"], "commit": r.get("commit") or "not recorded"}
        for b in levels:
            row[f"top1_at_{int(b)}B"] = at_bytes(tl, b)[0]
        rows.append(row)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    # the runs may be older than the report (a study reuses finished runs): both are stated
    made_on = sorted({str(r.get("commit") or "not recorded") for r in results})
    summary: dict[str, Any] = {"command": command, "commit": commit,
                               "runs_commits": made_on,
                               "budgets_bytes": levels, "conditions": []}
    for (robots, policy, strategy, lrn), runs in groups.items():
        cond: dict[str, Any] = {"robots": robots, "policy": policy, "strategy": strategy,
                                "learner": lrn, "seeds": [r["seed"] for r in runs]}
        for name, get in (("top1_end", lambda r: r["living"]["timeline"][-1]["top1_mean"]),
                          ("macro_end", lambda r: r["living"]["timeline"][-1]["macro_mean"]),
                          ("kt_bytes", lambda r: r["living"]["timeline"][-1]["kt_bytes"]),
                          ("exchanges", lambda r: r["living"]["counts"]["exchanges"]),
                          ("encounters", lambda r: r["living"]["counts"]["encounters"]),
                          ("best_robot_end", lambda r: max(x["top1_end"]
                                                           for x in r["living"]["robots"])),
                          ("peak_to_end_drop", lambda r: _ref(r, "peak_to_end_drop")),
                          ("floor_top1", lambda r: _ref(r, "floor_top1")),
                          ("pooled_top1", lambda r: _ref(r, "pooled_top1")),
                          ("contact_top1", lambda r: _ref(r, "contact_top1_mean")),
                          ("of_pooled", lambda r: _ref(r, "fractions", "of_pooled")),
                          ("of_contact", lambda r: _ref(r, "fractions", "of_contact")),
                          ("bytes_of_raw", lambda r: r["living"]["timeline"][-1]["kt_bytes"]
                           / _ref(r, "raw_rows_bytes")),
                          ("wall_s", lambda r: r["wall_seconds"])):
            cond[name] = _ms([float(get(r)) for r in runs])
        cond["at_budget"] = []
        for b in levels:
            vals = [at_bytes(r["living"]["timeline"], b) for r in runs]
            cond["at_budget"].append({"bytes": b, "top1": _ms([v for v, _ in vals]),
                                      "all_spent_it": all(s for _, s in vals)})
        summary["conditions"].append(cond)
    (out / "study.json").write_text(json.dumps(summary, indent=1))
    paths = _plots(groups, out)
    (out / "summary.md").write_text(_markdown(summary, results))
    return [out / "results.csv", out / "study.json", out / "summary.md", *paths]


def _fmt(ms: tuple[float, float], digits: int = 3) -> str:
    return f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def _mb(b: float) -> str:
    return f"{b / 1e6:.2f} MB" if b >= 1e5 else f"{b / 1e3:.0f} kB"


def _markdown(summary: dict[str, Any], results: list[dict[str, Any]]) -> str:
    r0 = results[0]
    f0 = r0["living"]
    levels = summary["budgets_bytes"]
    head = ["robots", "policy", "strategy", "learner", "seeds",
            *[f"top-1 at {_mb(b)}" for b in levels], "top-1 at the end", "peak-to-end drop",
            "floor", "contact ceiling", "pooled ceiling", "end / pooled", "end / contact",
            "KT bytes at the end", "KT / raw rows", "exchanges", "wall (s)"]
    lines = [f"# Living fleet: encounter policies, strategies and learners ({len(results)} "
             "runs)", "",
             f"Produced by `{summary['command']}`; report written on commit "
             f"{summary['commit']}, its runs made on commit"
             f"{'s' if len(summary['runs_commits']) > 1 else ''} "
             f"{', '.join(summary['runs_commits'])}.", "",
             f"Each run: robots on the simulated NCLT campus (real campus geometry, simulated "
             f"appearance and embeddings), {f0['duration_s']:g} s of virtual time (ticks of "
             f"{f0['tick_s']:g} s), radio range {f0['range_m']:g} m, MLP hidden {f0['hidden']}, "
             f"N = {f0['n']} per class (budget-aware). Fleet top-1 = the mean over robots of "
             "each robot's top-1 on the test session (all classes); ± = sd over seeds (each "
             "seed a different world: trajectories, appearance, classes).", "",
             "Top-1 at B bytes: the fleet's accuracy once its cumulative knowledge-transfer "
             "bytes (requests and answers of every exchange, lost attempts included) had "
             "reached at most B; `*`: some seed never spent B (its final value is used). "
             "Peak-to-end drop: the fleet's highest mean top-1 minus its last. References "
             "(results.json `living.references`, docs/fleet.md): floor = each robot's own "
             "first model; pooled ceiling = one model of the same width on every robot's "
             "data; contact ceiling = per robot, one model on the data of the robots whose "
             "knowledge could have reached it through the exchanges that happened. KT / raw "
             "rows: the fleet's KT bytes over what sending every robot's feature rows (f16) "
             "to every other robot would cost.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in summary["conditions"]:
        cells = [str(c["robots"]), c["policy"], c["strategy"], c["learner"],
                 ", ".join(map(str, c["seeds"]))]
        for a in c["at_budget"]:
            cells.append(_fmt(tuple(a["top1"])) + ("" if a["all_spent_it"] else " *"))
        cells += [_fmt(tuple(c["top1_end"])), _fmt(tuple(c["peak_to_end_drop"])),
                  _fmt(tuple(c["floor_top1"])), _fmt(tuple(c["contact_top1"])),
                  _fmt(tuple(c["pooled_top1"])), _fmt(tuple(c["of_pooled"]), 2),
                  _fmt(tuple(c["of_contact"]), 2), _mb(c["kt_bytes"][0]),
                  _fmt(tuple(c["bytes_of_raw"]), 3), f"{c['exchanges'][0]:.0f}",
                  f"{c['wall_s'][0]:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Plots: `fleet_accuracy.png` (top: accuracy against virtual time; bottom: "
              "against bytes; dotted: the pooled ceiling), `learned_from.png` (who learned "
              "from whom, one seed, the smallest fleet). Per-run rows: `results.csv`; "
              "aggregates: `study.json`.", ""]
    return "\n".join(lines)
