"""Sweep outputs: results.csv, reference levels, a plot like the paper's Fig. C; the summaries
(fleet.ccl_summary) are re-exported here for the supervisor."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from statistics import mean

import numpy as np

from fleet.ccl_summary import (  # noqa: F401 - the sweep's summary writers, callers use them here
    PAPER,
    sd,
    write_budget_summary,
    write_encoding_summary,
    write_summary,
)
from fleet.scenario import Scenario

CSV_COLUMNS = ("strategy", "n", "scenario", "seed", "stage", "accuracy", "macro_accuracy",
               "retention", "pseudo_samples", "bytes", "message_bytes", "query_bytes",
               "self_samples", "teacher_queries")
BUDGET_COLUMNS = ("budget", "n_used", "p_enc_used", "outcome")
ENCODING_COLUMNS = ("p_enc",)
FLOAT_COLUMNS = ("accuracy", "macro_accuracy", "retention")


def write_csv(rows: list[dict], path: Path, fingerprint: str = "") -> None:
    """One row per condition and stage; `fingerprint` (the machine's numeric fingerprint id,
    recordings.fingerprint) says where the numbers came from."""
    budgets = any(r.get("budget") for r in rows)
    encodings = any(r.get("p_enc") for r in rows)
    cols = (CSV_COLUMNS + (BUDGET_COLUMNS if budgets else ())
            + (ENCODING_COLUMNS if encodings else ()) + (("fingerprint",) if fingerprint else ()))
    rows = [{**r, "fingerprint": fingerprint} for r in rows]
    ordered = sorted(rows, key=lambda r: (r["strategy"], r["n"], r.get("budget", 0),
                                          r.get("p_enc", ""), r.get("seed", 0), r["scenario"],
                                          r["stage"]))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in ordered:
            w.writerow({k: (repr(float(r[k])) if k in FLOAT_COLUMNS else r.get(k, 0))
                        for k in cols})


def read_csv(path: Path) -> list[dict]:
    text = ("strategy", "p_enc_used", "outcome", "p_enc", "fingerprint", "level")
    with open(path) as fh:
        return [{k: (v if k in text else float(v) if k in FLOAT_COLUMNS else int(v))
                 for k, v in r.items()} for r in csv.DictReader(fh)]


def plot_budget(rows: list[dict], levels: dict[str, float], path: Path) -> None:
    """Accuracy after the last teacher against the per-encounter byte budget."""
    _plot_final(rows, "budget", levels, path,
                xlabel="budget per encounter (bytes the link's window can carry)",
                title="Budget-aware CCL")


def reference_levels(sc: Scenario) -> dict[str, float]:
    """Chance (uniform and majority class) and a supervised upper bound on the test session.

    The upper bound is one MLP trained with labels on every class of all 25 training
    sessions pooled (an oracle reference computed in-process: it breaks the fleet's
    locality on purpose), with the robots' own model and training settings.
    """
    from agents.learning.ccl.config import derive_seed, model_inputs
    from agents.learning.mlp import evaluate, train_supervised
    from bus_sim.world import World

    world = World(sc.world, seed=sc.seed)
    cfg = sc.learning.experiment_config()
    Xt, yt = world.features(world.test_date)
    counts = np.bincount(yt, minlength=world.num_classes)
    levels = {"chance_uniform": 1.0 / world.num_classes,
              "chance_majority": float(counts.max() / counts.sum()),
              "num_classes": float(world.num_classes)}
    if sc.sweep is not None and sc.sweep.upper_bound:
        parts = [world.features(d) for d in world.training_dates]
        X = model_inputs(np.concatenate([p[0] for p in parts]), cfg)
        y = np.concatenate([p[1] for p in parts]).astype(np.int64)
        model = train_supervised(X, y, world.num_classes,
                                 seed=derive_seed(sc.seed, 99, 0, "train"), config=cfg.train)
        acc, macro = evaluate(model, model_inputs(Xt, cfg), np.asarray(yt, np.int64))
        levels.update(upper_accuracy=float(acc), upper_macro_accuracy=float(macro),
                      upper_train_samples=float(len(y)))
    return levels


def plot_fig_c(rows: list[dict], levels: dict[str, float], path: Path) -> None:
    """The paper's Fig. C: accuracy after the last teacher against N, per strategy."""
    _plot_final(rows, "n", levels, path, xlabel="N (pseudo-samples per place class)",
                title="CCL on the simulated NCLT campus", upper=True)


def _plot_final(rows: list[dict], xkey: str, levels: dict[str, float], path: Path, *,
                xlabel: str, title: str, upper: bool = False) -> None:
    """Mean ± sd over scenarios of top-1 after the last stage, one line per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    last = max(r["stage"] for r in rows)
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            groups[(r["strategy"], r[xkey])].append(float(r["accuracy"]))
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for s in sorted({k[0] for k in groups}, key=lambda s: (s not in PAPER, s)):
        xs = sorted(x for t, x in groups if t == s)
        ax.errorbar(xs, [mean(groups[(s, x)]) for x in xs],
                    yerr=[sd(groups[(s, x)]) for x in xs], marker="o", capsize=3, label=s,
                    linestyle="-" if s in PAPER else "--")
    ax.axhline(levels["chance_uniform"], color="grey", linestyle=":", label="chance (1/|C|)")
    if upper and "upper_accuracy" in levels:
        ax.axhline(levels["upper_accuracy"], color="black", linestyle="-.",
                   label="supervised, all classes")
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("top-1 accuracy after the 3rd teacher")
    n_sc = max(len(v) for v in groups.values())
    ax.set_title(f"{title} (mean ± sd over {n_sc} scenarios)")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Rebuild summary.md and fig_c.png from a sweep folder's results.csv and levels.json."""
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m fleet.ccl_report")
    ap.add_argument("folder")
    ap.add_argument("--command", default="fleet up scenarios/paper_ccl.toml")
    args = ap.parse_args(argv)
    folder = Path(args.folder)
    rows = read_csv(folder / "results.csv")
    levels = json.loads((folder / "levels.json").read_text())
    plot_fig_c(rows, levels, folder / "fig_c.png")
    write_summary(rows, levels, folder / "summary.md", command=args.command)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

