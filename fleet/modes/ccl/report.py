"""CCL sweep outputs: results.csv, reference levels, Fig. C and the summaries in Markdown."""

# The one report module of a CCL sweep: `fleet up` writes with it (fleet.modes.ccl.mode) and
# the science run's reports (studies.ccl.report) build on its tables, claims and plots.

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from statistics import mean

import numpy as np

from agents.learning.ccl.registry import PAPER_STRATEGIES
from fleet.modes.ccl.claims import (
    CONFIDENCE,
    MARGIN,
    PAPER_READINGS,
    claims,
    mean_bytes,
    sd,
    stats,
)
from fleet.scenario import Scenario

CSV_COLUMNS = ("strategy", "n", "scenario", "seed", "stage", "accuracy", "macro_accuracy",
               "retention", "pseudo_samples", "bytes", "message_bytes", "query_bytes",
               "self_samples", "teacher_queries")
BUDGET_COLUMNS = ("budget", "n_used", "p_enc_used", "outcome")
ENCODING_COLUMNS = ("p_enc",)
FLOAT_COLUMNS = ("accuracy", "macro_accuracy", "retention")
BYTES_TITLE = "Pseudo-sample bytes per encounter (x and P, plus explicit queries)"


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
    """The rows of a results.csv (this module's or the science run's), typed."""
    text = ("strategy", "p_enc_used", "outcome", "p_enc", "fingerprint", "level")
    with open(path) as fh:
        return [{k: (v if k in text else float(v) if k in FLOAT_COLUMNS else int(v))
                 for k, v in r.items()} for r in csv.DictReader(fh)]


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


# ------------------------------------------------------------------------------------ plots
def plot_fig_c(rows: list[dict], levels: dict[str, float] | None, path: Path, *,
               refs: list[dict] | None = None) -> None:
    """The paper's Fig. C: top-1 after the last teacher against N, per strategy; with `levels`
    (reference_levels; the sweep) chance and the supervised upper bound, with `refs` (the
    stage references of fleet.modes.ccl.ceilings; the science run) the last stage's coverage
    ceiling and joint supervised accuracy."""
    _plot_final(rows, "n", path, xlabel="N (pseudo-samples per place class)",
                title="CCL on the simulated NCLT campus", levels=levels, refs=refs)


def plot_budget(rows: list[dict], levels: dict[str, float], path: Path) -> None:
    """Accuracy after the last teacher against the per-encounter byte budget."""
    _plot_final(rows, "budget", path,
                xlabel="budget per encounter (bytes the link's window can carry)",
                title="Budget-aware CCL", levels=levels)


def _plot_final(rows: list[dict], xkey: str, path: Path, *, xlabel: str, title: str,
                levels: dict[str, float] | None, refs: list[dict] | None = None) -> None:
    """Mean ± sd over seeds x scenarios of top-1 after the last stage, one line per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    last = max(r["stage"] for r in rows)
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            groups[(r["strategy"], r[xkey])].append(float(r["accuracy"]))
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for s in sorted({k[0] for k in groups}, key=lambda s: (s not in PAPER_READINGS, s)):
        xs = sorted(x for t, x in groups if t == s)
        ax.errorbar(xs, [mean(groups[(s, x)]) for x in xs],
                    yerr=[sd(groups[(s, x)]) for x in xs], marker="o", capsize=3, label=s,
                    linestyle="-" if s in PAPER_READINGS else "--")
    fin = [x for x in refs or [] if x["stage"] == last]
    if fin:
        ax.axhline(mean(x["coverage"] for x in fin), color="black", linestyle="--",
                   label=f"coverage ceiling (stage {last})")
        ax.axhline(mean(x["joint_accuracy"] for x in fin), color="black", linestyle="-.",
                   label=f"joint supervised (stage {last})")
    if levels is not None:
        ax.axhline(levels["chance_uniform"], color="grey", linestyle=":", label="chance (1/|C|)")
        if "upper_accuracy" in levels:
            ax.axhline(levels["upper_accuracy"], color="black", linestyle="-.",
                       label="supervised, all classes")
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("top-1 after the 3rd teacher")
    n = max(len(v) for v in groups.values())
    ax.set_title(f"{title} (mean ± sd over {n} seed×scenario students)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------- tables
def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """The lines of one Markdown table (every table of the summaries)."""
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def mean_sd(xs: Sequence[float]) -> str:
    """`mean ± sd` of the values ("-" for none)."""
    return f"{mean(xs):.3f} ± {sd(list(xs)):.3f}" if xs else "-"


def fmt_stat(t: tuple[float, float, int]) -> str:
    """`mean ± sd` of one cell of claims.stats."""
    return f"{t[0]:.3f} ± {t[1]:.3f}"


def strategy_n_table(cells: dict[tuple[str, int], str], strategies: list[str],
                     ns: list[int]) -> list[str]:
    """A Markdown table of (strategy, N) cells: a row per strategy, "-" where none ran."""
    return markdown_table(["strategy"] + [f"N={n}" for n in ns],
                          [[s] + [cells.get((s, n), "-") for n in ns] for s in strategies])


TIE_RULE = ("Verdicts on paired differences (one per student: seed × scenario j; every "
            "strategy meets the same teachers from the same stage-0 student): a difference a − b "
            f"is decided when the {CONFIDENCE * 100:.0f} % t-interval of its mean excludes 0 and "
            f"|mean| ≥ {MARGIN}, else it is a tie; a claim is supported when each comparison it "
            "needs is decided its way, not supported when one is decided against it, tie "
            "otherwise. Shown: mean difference [interval], wins (students with a > b) of n, t.")


def claims_table(rows: list[dict]) -> list[str]:
    """The paper's claims (fleet.modes.ccl.claims) judged on these rows, as a table after the
    tie rule."""
    body = [[t, rule, f"**{v}**", d] for t, rule, v, d in claims(rows)]
    return [TIE_RULE, "", *markdown_table(["claim", "our test", "verdict",
                                           "means; paired differences"], body)]


def paper_first(strategies: set[str]) -> list[str]:
    """The paper's strategies first, then ours, each alphabetically."""
    return sorted(strategies, key=lambda s: (s not in PAPER_STRATEGIES, s))


# -------------------------------------------------------------------------------- summaries
def write_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                  command: str) -> None:
    """summary.md of a sweep: top-1, macro and bytes per strategy and N, and the claims."""
    st, stm = stats(rows), stats(rows, "macro_accuracy")
    byt = mean_bytes(rows)
    ns = sorted({n for _, n in st})
    strategies = paper_first({s for s, _ in st})
    n_sc = max(c for *_, c in st.values())
    lines = [
        "# CCL sweep: accuracy after the third teacher",
        "",
        f"Made by `{command}`. The world is simulated (real NCLT campus geometry, simulated "
        "appearance; see docs/world.md): these are numbers about that world, not the paper's.",
        "",
        f"Mean ± sd over {n_sc} scenarios (j), top-1 on the test session 2012-08-04 after the "
        "student met its three teachers; |C| = "
        f"{int(levels['num_classes'])}.",
        "",
        f"- chance: {levels['chance_uniform']:.3f} (uniform 1/|C|), "
        f"{levels['chance_majority']:.3f} (always the majority class)",
    ]
    if "upper_accuracy" in levels:
        lines.append(f"- supervised upper bound (one MLP on every class of all 25 training "
                     f"sessions, {int(levels['upper_train_samples'])} samples): top-1 "
                     f"{levels['upper_accuracy']:.3f}, macro {levels['upper_macro_accuracy']:.3f}")
    for title, cell in (("Top-1 accuracy", lambda k: fmt_stat(st[k])),
                        ("Macro (class-averaged) accuracy", lambda k: fmt_stat(stm[k])),
                        (BYTES_TITLE, lambda k: f"{byt[k]:.0f}")):
        lines += ["", f"## {title}", "",
                  *strategy_n_table({k: cell(k) for k in st}, strategies, ns)]
    lines += ["", "## The paper's claims (Sec. V-B) against this run", "", *claims_table(rows)]
    lines += ours_vs_entropy(st, byt, ns)
    path.write_text("\n".join(lines) + "\n")


def ours_vs_entropy(st: dict, byt: dict, ns: list[int]) -> list[str]:
    """Our strategies against Entropy at equal N (k-hot answers: equal bytes too)."""
    ours = sorted({s for s, _ in st if s not in PAPER_STRATEGIES})
    if not ours or not any(("entropy", n) in st for n in ns):
        return []
    rows = []
    for s in ours:
        cells = [f"{s} − entropy"]
        for n in ns:
            if (s, n) in st and ("entropy", n) in st:
                d = st[(s, n)][0] - st[("entropy", n)][0]
                same = byt.get((s, n)) == byt.get(("entropy", n))
                cells.append(f"{d:+.3f}" + ("" if same else " (bytes differ)"))
            else:
                cells.append("-")
        rows.append(cells)
    return ["", "## Ours against Entropy at equal N and equal bytes", "",
            *markdown_table(["strategy"] + [f"N={n}" for n in ns], rows)]


def _last_stage(rows: list[dict], key: Callable[[dict], tuple]
                ) -> tuple[dict[tuple, list[float]], dict[tuple, list[dict]]]:
    """Top-1 after the last stage per key, and the encounter rows (stage > 0) per key."""
    last = max(r["stage"] for r in rows)
    acc: dict[tuple, list[float]] = defaultdict(list)
    enc: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            acc[key(r)].append(float(r["accuracy"]))
        if r["stage"] > 0:
            enc[key(r)].append(r)
    return acc, enc


def write_encoding_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                           command: str) -> None:
    """Accuracy against pseudo-sample bytes for each wire encoding of P(y|x)."""
    acc, enc = _last_stage(rows, lambda r: (r["strategy"], r["n"], r["p_enc"]))
    byt = {k: mean(int(r["bytes"]) / max(1, int(r["pseudo_samples"])) for r in v)
           for k, v in enc.items()}
    n_sc = max(len(v) for v in acc.values())
    lines = ["# Wire encodings of P(y|x): accuracy against bytes", "",
             f"Made by `{command}`. Simulated world (docs/world.md). Mean ± sd over {n_sc} "
             "scenarios, top-1 after the third teacher; bytes per pseudo-sample are exact "
             f"(x and P); chance {levels['chance_uniform']:.3f}.", "",
             *markdown_table(
                 ["strategy", "N", "P encoding", "bytes / pseudo-sample", "top-1"],
                 [[key[0], str(key[1]), key[2], f"{byt[key]:.0f}", mean_sd(acc[key])]
                  for key in sorted(acc, key=lambda k: (k[0], k[1], -byt[k]))])]
    path.write_text("\n".join(lines) + "\n")


def write_budget_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                         command: str) -> None:
    """Accuracy, N actually asked for, and bytes delivered, per strategy and budget."""
    acc, enc = _last_stage(rows, lambda r: (r["strategy"], r["budget"]))
    budgets = sorted({b for _, b in acc})
    n_sc = max(len(v) for v in acc.values())
    lines = ["# Budget-aware CCL: accuracy against the bytes an encounter can carry", "",
             f"Made by `{command}`. Simulated world (docs/world.md). Each encounter is a link "
             "whose window carries the budget; the student asks for the largest N (at most "
             "the sweep's N) and the encoding whose answer fits (agents/budget.py "
             f"fit_budget). Mean ± sd over {n_sc} scenarios, top-1 after the third teacher; "
             f"chance {levels['chance_uniform']:.3f}.", "",
             *markdown_table(
                 ["strategy"] + [f"{b} B" for b in budgets],
                 [[s] + [f"{mean_sd(acc[(s, b)])} "
                         f"(N≈{mean(int(r['n_used']) for r in enc[(s, b)]):.1f})"
                         if (s, b) in acc else "-" for b in budgets]
                  for s in paper_first({s for s, _ in acc})])]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Rebuild summary.md and fig_c.png from a sweep folder's results.csv and levels.json."""
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m fleet.modes.ccl.report")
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
