"""Plots of a living fleet: accuracy against virtual time and against bytes; who learned from
whom (a graph: an arrow teacher -> student per pair, as wide as the times it learned)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fleet.runs import open_run


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves(ax_time: Any, ax_bytes: Any, fleet: dict[str, Any], label: str,
           colour: Any = None) -> None:
    """Fleet mean top-1 (± sd band) against virtual time and against cumulative KT bytes."""
    tl = fleet["timeline"]
    t = [p["t_s"] / 60 for p in tl]
    mu = [p["top1_mean"] for p in tl]
    sd = [p["top1_sd"] for p in tl]
    b = [p["kt_bytes"] / 1e6 for p in tl]
    line = ax_time.plot(t, mu, label=label, color=colour)[0]
    ax_time.fill_between(t, [a - s for a, s in zip(mu, sd, strict=True)],
                         [a + s for a, s in zip(mu, sd, strict=True)], alpha=0.15,
                         color=line.get_color())
    ax_bytes.plot(b, mu, label=label, color=line.get_color())


def learned_graph(ax: Any, fleet: dict[str, Any], title: str) -> None:
    robots = [r["id"] for r in fleet.get("robots", [])]
    if not robots:
        return
    pos = {r: (math.cos(2 * math.pi * i / len(robots)), math.sin(2 * math.pi * i / len(robots)))
           for i, r in enumerate(robots)}
    edges = fleet.get("learned_from", [])
    most = max((e["times"] for e in edges), default=1)
    for e in edges:
        (x0, y0), (x1, y1) = pos[e["teacher"]], pos[e["student"]]
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0),
                    arrowprops={"arrowstyle": "-|>", "lw": 0.5 + 2.5 * e["times"] / most,
                                "alpha": 0.6, "color": "tab:blue",
                                "shrinkA": 6, "shrinkB": 6})
    end = {r["id"]: r["top1_end"] for r in fleet["robots"]}
    ax.scatter([pos[r][0] for r in robots], [pos[r][1] for r in robots],
               c=[end[r] for r in robots], cmap="viridis", vmin=0, vmax=max(0.6, *end.values()),
               s=60, zorder=3)
    if len(robots) <= 32:
        for r in robots:
            ax.text(pos[r][0] * 1.12, pos[r][1] * 1.12, r, ha="center", va="center", fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.axis("off")


def run_plots(results_json: Path, out_dir: Path) -> list[Path]:
    """timeline.png and learned_from.png of one run."""
    res = open_run(Path(results_json).parent).results
    fleet = res.get("living", {})
    if not fleet.get("timeline"):
        return []
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    curves(a, b, fleet, f"{fleet['policy']} / {fleet['strategy']}")
    a.set(xlabel="virtual time (min)", ylabel="fleet top-1 (mean ± sd)")
    b.set(xlabel="cumulative knowledge-transfer bytes (MB)", ylabel="fleet top-1 (mean)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{res['scenario']}: {fleet['robots_planned']} robots, range "
                 f"{fleet['range_m']:g} m, seed {res['seed']}", fontsize=10)
    fig.tight_layout()
    p1 = out_dir / "timeline.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 6))
    learned_graph(ax, fleet, "who learned from whom (teacher -> student); colour: final top-1")
    p2 = out_dir / "learned_from.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]
