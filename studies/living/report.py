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

Key = tuple[str, str]  # (policy, strategy)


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


def _grouped(results: list[dict[str, Any]]) -> dict[Key, list[dict[str, Any]]]:
    g: dict[Key, list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        g[(r["living"]["policy"], r["living"]["strategy"])].append(r)
    for v in g.values():
        v.sort(key=lambda r: r["seed"])
    return dict(sorted(g.items()))


def _plots(groups: dict[Key, list[dict[str, Any]]], out: Path) -> list[Path]:
    plt = _plt()
    strategies = sorted({s for _, s in groups})
    colours = {"traveller": "tab:orange", "gossip": "tab:red", "novelty": "tab:green"}
    fig, axes = plt.subplots(2, len(strategies), figsize=(6 * len(strategies), 8),
                             squeeze=False)
    for (policy, strategy), runs in groups.items():
        col = strategies.index(strategy)
        c = colours.get(policy)
        ticks = min(len(r["living"]["timeline"]) for r in runs)
        t = [runs[0]["living"]["timeline"][i]["t_s"] / 60 for i in range(ticks)]
        per = [[r["living"]["timeline"][i]["top1_mean"] for r in runs] for i in range(ticks)]
        mu = [statistics.fmean(v) for v in per]
        sd = [statistics.stdev(v) if len(v) > 1 else 0.0 for v in per]
        ax = axes[0][col]
        ax.plot(t, mu, color=c, label=f"{policy} ({len(runs)} seeds)")
        ax.fill_between(t, [a - s for a, s in zip(mu, sd, strict=True)],
                        [a + s for a, s in zip(mu, sd, strict=True)], color=c, alpha=0.15)
        ax = axes[1][col]
        for k, r in enumerate(runs):
            tl = r["living"]["timeline"]
            ax.plot([max(1, p["kt_bytes"]) for p in tl], [p["top1_mean"] for p in tl],
                    color=c, alpha=0.8, lw=1.2, label=policy if k == 0 else None)
    for col, strategy in enumerate(strategies):
        axes[0][col].set(title=f"strategy {strategy}", xlabel="virtual time (min)",
                         ylabel="fleet top-1, mean over robots (band: sd over seeds)")
        axes[1][col].set(xscale="log", xlabel="cumulative knowledge-transfer bytes of the fleet",
                         ylabel="fleet top-1 (one line per seed)")
        for ax in (axes[0][col], axes[1][col]):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    p1 = out / "fleet_accuracy.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(len(strategies), 3, figsize=(15, 5 * len(strategies)),
                             squeeze=False)
    for (policy, strategy), runs in groups.items():
        row = strategies.index(strategy)
        col = ["traveller", "gossip", "novelty"].index(policy) if policy in colours else 0
        learned_graph(axes[row][col], runs[0]["living"],
                      f"{policy} / {strategy}, seed {runs[0]['seed']}: who learned from whom")
    fig.tight_layout()
    p2 = out / "learned_from.png"
    fig.savefig(p2, dpi=100)
    plt.close(fig)
    return [p1, p2]


def write_report(results: list[dict[str, Any]], out: Path, *, command: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    if not results:
        return []
    groups = _grouped(results)
    levels = budgets(results)
    rows = []
    for r in results:
        f = r["living"]
        tl = f["timeline"]
        row = {"policy": f["policy"], "strategy": f["strategy"], "seed": r["seed"],
               "robots": len(r["robots"]), "duration_s": f["duration_s"],
               "top1_start": tl[0]["top1_mean"], "top1_end": tl[-1]["top1_mean"],
               "top1_end_sd_robots": tl[-1]["top1_sd"], "macro_end": tl[-1]["macro_mean"],
               "kt_bytes": tl[-1]["kt_bytes"], "encounters": f["counts"]["encounters"],
               "exchanges": f["counts"]["exchanges"],
               "learned": f["counts"]["exchange_outcomes"].get("learned", 0),
               "classes_end_mean": statistics.fmean(tl[-1]["classes_known"].values()),
               "wall_s": r["wall_seconds"]}
        for b in levels:
            row[f"top1_at_{int(b)}B"] = at_bytes(tl, b)[0]
        rows.append(row)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary: dict[str, Any] = {"command": command, "budgets_bytes": levels, "conditions": []}
    for (policy, strategy), runs in groups.items():
        cond: dict[str, Any] = {"policy": policy, "strategy": strategy,
                                "seeds": [r["seed"] for r in runs]}
        for name, get in (("top1_end", lambda r: r["living"]["timeline"][-1]["top1_mean"]),
                          ("macro_end", lambda r: r["living"]["timeline"][-1]["macro_mean"]),
                          ("kt_bytes", lambda r: r["living"]["timeline"][-1]["kt_bytes"]),
                          ("exchanges", lambda r: r["living"]["counts"]["exchanges"]),
                          ("encounters", lambda r: r["living"]["counts"]["encounters"]),
                          ("best_robot_end", lambda r: max(x["top1_end"]
                                                           for x in r["living"]["robots"])),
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
    head = ["policy", "strategy", "seeds", *[f"top-1 at {_mb(b)}" for b in levels],
            "top-1 at the end", "best robot at the end", "KT bytes at the end", "exchanges",
            "wall (s)"]
    lines = [f"# Living fleet: encounter policies at equal bytes ({len(results)} runs)", "",
             f"Produced by `{summary['command']}`.", "",
             f"Each run: {len(r0['robots'])} robots on the simulated NCLT campus, "
             f"{f0['duration_s']:g} s of virtual time (ticks of {f0['tick_s']:g} s), radio "
             f"range {f0['range_m']:g} m, MLP hidden {f0['hidden']}, N = {f0['n']} per class "
             "(budget-aware). Fleet top-1 = the mean over robots of each robot's top-1 on the "
             "test session (all classes); ± = sd over seeds (each seed a different world: "
             "trajectories, appearance, classes).", "",
             "Top-1 at B bytes: the fleet's accuracy once its cumulative knowledge-transfer "
             "bytes (requests and answers of every exchange, lost attempts included) had "
             "reached at most B; `*`: some seed never spent B (its final value is used). Best "
             "robot: the highest top-1 of one robot at the end (the traveller's own, when "
             "only it learns).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in summary["conditions"]:
        cells = [c["policy"], c["strategy"], ", ".join(map(str, c["seeds"]))]
        for a in c["at_budget"]:
            cells.append(_fmt(tuple(a["top1"])) + ("" if a["all_spent_it"] else " *"))
        cells += [_fmt(tuple(c["top1_end"])), _fmt(tuple(c["best_robot_end"])),
                  _mb(c["kt_bytes"][0]),
                  f"{c['exchanges'][0]:.0f}", f"{c['wall_s'][0]:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Plots: `fleet_accuracy.png` (top: accuracy against virtual time; bottom: "
              "against bytes), `learned_from.png` (who learned from whom, seed shown). "
              "Per-run rows: `results.csv`; aggregates: `study.json`.", ""]
    return "\n".join(lines)
