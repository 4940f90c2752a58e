"""Plots of the CCL science run: Fig. C over seeds x scenarios, and its per-stage companion."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from statistics import mean

from fleet.ccl_claims import PAPER_READINGS
from fleet.ccl_summary import sd


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig_c(rows: list[dict], refs: list[dict], levels: dict, path: Path) -> None:
    """Top-1 after the third teacher against N per strategy, with the stage-3 coverage ceiling
    and joint supervised accuracy (mean over seeds x scenarios)."""
    plt = _plt()
    last = max(r["stage"] for r in rows)
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            groups[(r["strategy"], r["n"])].append(float(r["accuracy"]))
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for s in sorted({k[0] for k in groups}, key=lambda s: (s not in PAPER_READINGS, s)):
        xs = sorted(x for t, x in groups if t == s)
        ax.errorbar(xs, [mean(groups[(s, x)]) for x in xs],
                    yerr=[sd(groups[(s, x)]) for x in xs], marker="o", capsize=3, label=s,
                    linestyle="-" if s in PAPER_READINGS else "--")
    fin = [x for x in refs if x["stage"] == last]
    if fin:
        ax.axhline(mean(x["coverage"] for x in fin), color="black", linestyle="--",
                   label="coverage ceiling (stage 3)")
        ax.axhline(mean(x["joint_accuracy"] for x in fin), color="black", linestyle="-.",
                   label="joint supervised (stage 3)")
    ax.set_xscale("log")
    ax.set_xlabel("N (pseudo-samples per place class)")
    ax.set_ylabel("top-1 after the 3rd teacher")
    n = max(len(v) for v in groups.values())
    ax.set_title(f"CCL on the simulated NCLT campus (mean ± sd over {n} seed×scenario students)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_stages(rows: list[dict], refs: list[dict], path: Path) -> None:
    """Stages 0-3 at the largest N: top-1 (left) and retention (right) per strategy, with the
    coverage ceiling and joint supervised accuracy per stage."""
    plt = _plt()
    top = max(r["n"] for r in rows)
    stages = sorted({r["stage"] for r in rows})
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=120)
    for s in sorted({r["strategy"] for r in rows}, key=lambda s: (s not in PAPER_READINGS, s)):
        for ax, key in ((a1, "accuracy"), (a2, "retention")):
            ys = [[float(r[key]) for r in rows
                   if r["strategy"] == s and r["n"] == top and r["stage"] == st] for st in stages]
            ax.errorbar(stages, [mean(y) for y in ys], yerr=[sd(y) for y in ys], marker="o",
                        capsize=2, label=s, linestyle="-" if s in PAPER_READINGS else "--")
    for key, style, label in (("coverage", "--", "coverage ceiling"),
                              ("joint_accuracy", "-.", "joint supervised")):
        ys = [mean(x[key] for x in refs if x["stage"] == st) for st in stages]
        a1.plot(stages, ys, color="black", linestyle=style, linewidth=2, label=label)
    a1.set_title(f"top-1 on the test session, N = {top}")
    a2.set_title("retention: top-1 on the student's stage-0 classes")
    for ax in (a1, a2):
        ax.set_xticks(stages)
        ax.set_xlabel("stage (teachers met)")
        ax.grid(alpha=0.3)
    a1.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
