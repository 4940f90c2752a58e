"""The CCL science run's per-stage companion of Fig. C (Fig. C itself: fleet.modes.ccl.report)."""

from __future__ import annotations

from pathlib import Path
from statistics import mean

from fleet.modes.ccl.claims import PAPER_READINGS, sd


def plot_stages(rows: list[dict], refs: list[dict], path: Path) -> None:
    """Stages 0-3 at the largest N: top-1 (left) and retention (right) per strategy, with the
    coverage ceiling and joint supervised accuracy per stage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
