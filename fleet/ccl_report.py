"""Sweep outputs: results.csv, a plot like the paper's Fig. C, and a claims summary."""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from statistics import mean, stdev

import numpy as np

from fleet.scenario import Scenario

CSV_COLUMNS = ("strategy", "n", "scenario", "stage", "accuracy", "macro_accuracy",
               "pseudo_samples", "bytes", "message_bytes", "query_bytes", "self_samples",
               "teacher_queries")
BUDGET_COLUMNS = ("budget", "n_used", "p_enc_used", "outcome")
ENCODING_COLUMNS = ("p_enc",)
PAPER = ("us", "rr", "entropy", "replay", "prior", "mixup")


def write_csv(rows: list[dict], path: Path, fingerprint: str = "") -> None:
    """One row per condition and stage; `fingerprint` (the machine's numeric fingerprint id,
    recordings.fingerprint) says where the numbers came from."""
    budgets = any(r.get("budget") for r in rows)
    encodings = any(r.get("p_enc") for r in rows)
    cols = (CSV_COLUMNS + (BUDGET_COLUMNS if budgets else ())
            + (ENCODING_COLUMNS if encodings else ()) + (("fingerprint",) if fingerprint else ()))
    rows = [{**r, "fingerprint": fingerprint} for r in rows]
    ordered = sorted(rows, key=lambda r: (r["strategy"], r["n"], r.get("budget", 0),
                                          r.get("p_enc", ""), r["scenario"], r["stage"]))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in ordered:
            w.writerow({k: (repr(float(r[k])) if k.endswith("accuracy") else r[k])
                        for k in cols})


def read_csv(path: Path) -> list[dict]:
    text = ("strategy", "p_enc_used", "outcome", "p_enc", "fingerprint")
    with open(path) as fh:
        return [{k: (v if k in text else float(v) if k.endswith("accuracy") else int(v))
                 for k, v in r.items()} for r in csv.DictReader(fh)]


def plot_budget(rows: list[dict], levels: dict[str, float], path: Path) -> None:
    """Accuracy after the last teacher against the per-encounter byte budget."""
    _plot_final(rows, "budget", levels, path,
                xlabel="budget per encounter (bytes the link's window can carry)",
                title="Budget-aware CCL")


def _sd(xs: list[float]) -> float:
    return stdev(xs) if len(xs) > 1 else 0.0


def final_stats(rows: list[dict], key: str = "accuracy") -> dict[tuple[str, int], tuple]:
    """(strategy, n) -> (mean, sd, count) of `key` after the last stage, over scenarios."""
    last = max(r["stage"] for r in rows)
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            groups[(r["strategy"], r["n"])].append(float(r[key]))
    return {k: (mean(v), _sd(v), len(v)) for k, v in sorted(groups.items())}


def mean_bytes(rows: list[dict]) -> dict[tuple[str, int], float]:
    groups: dict[tuple[str, int], list[int]] = defaultdict(list)
    for r in rows:
        if r["stage"] > 0:
            groups[(r["strategy"], r["n"])].append(int(r["bytes"]) + int(r["query_bytes"]))
    return {k: mean(v) for k, v in groups.items()}


def reference_levels(sc: Scenario) -> dict[str, float]:
    """Chance (uniform and majority class) and a supervised upper bound on the test session.

    The upper bound is one MLP trained with labels on every class of all 25 training
    sessions pooled (an oracle reference computed in-process: it breaks the fleet's
    locality on purpose), with the robots' own model and training settings.
    """
    from agents.learning.ccl.experiment import _inputs as model_inputs
    from agents.learning.ccl.experiment import derive_seed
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
                    yerr=[_sd(groups[(s, x)]) for x in xs], marker="o", capsize=3, label=s,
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


def _fmt(t: tuple) -> str:
    return f"{t[0]:.3f} ± {t[1]:.3f}"


def claims(rows: list[dict]) -> list[tuple[str, str, bool | None, str]]:
    """The paper's qualitative claims (Sec. V-B), each with our test rule and verdict."""
    st = final_stats(rows)
    byt = mean_bytes(rows)
    ns = sorted({n for _, n in st})
    have = {s for s, _ in st}

    def acc(s: str, n: int) -> float:
        return st[(s, n)][0]

    def avg(s: str) -> float:
        return mean(acc(s, n) for n in ns)

    out: list[tuple[str, str, bool | None, str]] = []

    def claim(text: str, rule: str, needs: tuple[str, ...], test) -> None:
        if not set(needs) <= have:
            out.append((text, rule, None, f"not run (needs {', '.join(needs)})"))
            return
        ok, detail = test()
        out.append((text, rule, ok, detail))

    others = [s for s in PAPER if s in have]
    top = ns[-1]
    claim("Replay performs best", f"Replay has the highest mean top-1 of the paper's strategies "
          f"at the largest N ({top})", ("replay",),
          lambda: (all(acc("replay", top) >= acc(s, top) for s in others),
                   ", ".join(f"{s} {acc(s, top):.3f}" for s in others)))
    claim("US performs worst", "US has the lowest mean top-1 at every N", ("us",),
          lambda: (all(acc("us", n) <= min(acc(s, n) for s in others) for n in ns),
                   "; ".join(f"N={n}: US {acc('us', n):.3f}, min of others "
                             f"{min(acc(s, n) for s in others if s != 'us'):.3f}" for n in ns)))
    claim("RR is surprisingly good", "RR, averaged over N, beats US and Prior",
          ("rr", "us", "prior"),
          lambda: (avg("rr") > avg("us") and avg("rr") > avg("prior"),
                   f"RR {avg('rr'):.3f}, US {avg('us'):.3f}, Prior {avg('prior'):.3f}"))
    small = ns[:2]
    claim("Entropy ≥ RR, especially at small N",
          f"mean top-1 of Entropy ≥ RR at the two smallest N ({', '.join(map(str, small))})",
          ("entropy", "rr"),
          lambda: (all(acc("entropy", n) >= acc("rr", n) for n in small),
                   "; ".join(f"N={n}: Entropy {acc('entropy', n):.3f}, RR {acc('rr', n):.3f}"
                             for n in small)))
    claim("Mixup close to Replay at a fraction of its cost",
          f"at N={top}: Mixup's top-1 within 0.05 of Replay's and its pseudo-sample bytes "
          "at most half of Replay's", ("mixup", "replay"),
          lambda: (acc("replay", top) - acc("mixup", top) <= 0.05
                   and byt[("mixup", top)] <= 0.5 * byt[("replay", top)],
                   f"Mixup {acc('mixup', top):.3f} vs Replay {acc('replay', top):.3f}; bytes "
                   f"per stage {byt[('mixup', top)]:.0f} vs {byt[('replay', top)]:.0f}"))
    claim("Prior performs poorly", "Prior, averaged over N, is below RR and Entropy",
          ("prior", "rr", "entropy"),
          lambda: (avg("prior") < avg("rr") and avg("prior") < avg("entropy"),
                   f"Prior {avg('prior'):.3f}, RR {avg('rr'):.3f}, "
                   f"Entropy {avg('entropy'):.3f}"))
    return out


def write_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                  command: str) -> None:
    st, stm = final_stats(rows), final_stats(rows, "macro_accuracy")
    byt = mean_bytes(rows)
    ns = sorted({n for _, n in st})
    strategies = sorted({s for s, _ in st}, key=lambda s: (s not in PAPER, s))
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
    lines += ["", "## Top-1 accuracy", "", "| strategy | " + " | ".join(f"N={n}" for n in ns)
              + " |", "|---|" + "---|" * len(ns)]
    for s in strategies:
        lines.append(f"| {s} | " + " | ".join(_fmt(st[(s, n)]) if (s, n) in st else "-"
                                              for n in ns) + " |")
    lines += ["", "## Macro (class-averaged) accuracy", "",
              "| strategy | " + " | ".join(f"N={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for s in strategies:
        lines.append(f"| {s} | " + " | ".join(_fmt(stm[(s, n)]) if (s, n) in stm else "-"
                                              for n in ns) + " |")
    lines += ["", "## Pseudo-sample bytes per encounter (x and P, plus explicit queries)", "",
              "| strategy | " + " | ".join(f"N={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
    for s in strategies:
        lines.append(f"| {s} | " + " | ".join(f"{byt[(s, n)]:.0f}" if (s, n) in byt else "-"
                                              for n in ns) + " |")
    lines += ["", "## The paper's claims (Sec. V-B) against this run", "",
              "| claim | our test | verdict | numbers |", "|---|---|---|---|"]
    for text, rule, ok, detail in claims(rows):
        verdict = "not run" if ok is None else ("supported" if ok else "not supported")
        lines.append(f"| {text} | {rule} | **{verdict}** | {detail} |")
    lines += ours_vs_entropy(st, byt, ns)
    path.write_text("\n".join(lines) + "\n")


def ours_vs_entropy(st: dict, byt: dict, ns: list[int]) -> list[str]:
    """Our strategies against Entropy at equal N (k-hot answers: equal bytes too)."""
    ours = sorted({s for s, _ in st if s not in PAPER})
    if not ours or not any(("entropy", n) in st for n in ns):
        return []
    out = ["", "## Ours against Entropy at equal N and equal bytes", "",
           "| strategy | " + " | ".join(f"N={n}" for n in ns) + " |",
           "|---|" + "---|" * len(ns)]
    for s in ours:
        cells = []
        for n in ns:
            if (s, n) in st and ("entropy", n) in st:
                d = st[(s, n)][0] - st[("entropy", n)][0]
                same = byt.get((s, n)) == byt.get(("entropy", n))
                cells.append(f"{d:+.3f}" + ("" if same else " (bytes differ)"))
            else:
                cells.append("-")
        out.append(f"| {s} − entropy | " + " | ".join(cells) + " |")
    return out


def write_encoding_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                           command: str) -> None:
    """Accuracy against pseudo-sample bytes for each wire encoding of P(y|x)."""
    last = max(r["stage"] for r in rows)
    acc: dict[tuple[str, int, str], list[float]] = defaultdict(list)
    byt: dict[tuple[str, int, str], list[int]] = defaultdict(list)
    for r in rows:
        key = (r["strategy"], r["n"], r["p_enc"])
        if r["stage"] == last:
            acc[key].append(float(r["accuracy"]))
        if r["stage"] > 0:
            byt[key].append(int(r["bytes"]) / max(1, int(r["pseudo_samples"])))
    n_sc = max(len(v) for v in acc.values())
    lines = ["# Wire encodings of P(y|x): accuracy against bytes", "",
             f"Made by `{command}`. Simulated world (docs/world.md). Mean ± sd over {n_sc} "
             "scenarios, top-1 after the third teacher; bytes per pseudo-sample are exact "
             f"(x and P); chance {levels['chance_uniform']:.3f}.", "",
             "| strategy | N | P encoding | bytes / pseudo-sample | top-1 |",
             "|---|---|---|---|---|"]
    for key in sorted(acc, key=lambda k: (k[0], k[1], -mean(byt[k]))):
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {mean(byt[key]):.0f} | "
                     f"{_fmt((mean(acc[key]), _sd(acc[key])))} |")
    path.write_text("\n".join(lines) + "\n")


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


def write_budget_summary(rows: list[dict], levels: dict[str, float], path: Path, *,
                         command: str) -> None:
    """Accuracy, N actually asked for, and bytes delivered, per strategy and budget."""
    last = max(r["stage"] for r in rows)
    acc: dict[tuple[str, int], list[float]] = defaultdict(list)
    used: dict[tuple[str, int], list[int]] = defaultdict(list)
    for r in rows:
        key = (r["strategy"], r["budget"])
        if r["stage"] == last:
            acc[key].append(float(r["accuracy"]))
        if r["stage"] > 0:
            used[key].append(int(r["n_used"]))
    budgets = sorted({b for _, b in acc})
    strategies = sorted({s for s, _ in acc}, key=lambda s: (s not in PAPER, s))
    n_sc = max(len(v) for v in acc.values())
    lines = ["# Budget-aware CCL: accuracy against the bytes an encounter can carry", "",
             f"Made by `{command}`. Simulated world (docs/world.md). Each encounter is a link "
             "whose window carries the budget; the student asks for the largest N (at most "
             "the sweep's N) and the encoding whose answer fits (agents/student.py "
             f"fit_budget). Mean ± sd over {n_sc} scenarios, top-1 after the third teacher; "
             f"chance {levels['chance_uniform']:.3f}.", "",
             "| strategy | " + " | ".join(f"{b} B" for b in budgets) + " |",
             "|---|" + "---|" * len(budgets)]
    for s in strategies:
        lines.append(f"| {s} | " + " | ".join(
            f"{_fmt((mean(acc[(s, b)]), _sd(acc[(s, b)])))} (N≈{mean(used[(s, b)]):.1f})"
            if (s, b) in acc else "-" for b in budgets) + " |")
    path.write_text("\n".join(lines) + "\n")
