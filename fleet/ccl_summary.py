"""Sweep summaries in Markdown: accuracy, bytes and the paper's claims, from results rows."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from statistics import mean, stdev

from agents.learning.ccl.registry import PAPER_STRATEGIES

PAPER = PAPER_STRATEGIES  # the paper's six; the others are ours


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """The lines of one Markdown table (every table of the summaries)."""
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def sd(xs: list[float]) -> float:
    """Sample standard deviation (0 for a single value)."""
    return stdev(xs) if len(xs) > 1 else 0.0


def final_stats(rows: list[dict], key: str = "accuracy") -> dict[tuple[str, int], tuple]:
    """(strategy, n) -> (mean, sd, count) of `key` after the last stage, over scenarios."""
    last = max(r["stage"] for r in rows)
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == last:
            groups[(r["strategy"], r["n"])].append(float(r[key]))
    return {k: (mean(v), sd(v), len(v)) for k, v in sorted(groups.items())}


def mean_bytes(rows: list[dict]) -> dict[tuple[str, int], float]:
    groups: dict[tuple[str, int], list[int]] = defaultdict(list)
    for r in rows:
        if r["stage"] > 0:
            groups[(r["strategy"], r["n"])].append(int(r["bytes"]) + int(r["query_bytes"]))
    return {k: mean(v) for k, v in groups.items()}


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
    head = ["strategy"] + [f"N={n}" for n in ns]

    def by_n(cell) -> list[list[str]]:  # noqa: ANN001 - (strategy, n) -> the cell's text
        return [[s] + [cell(s, n) if (s, n) in st else "-" for n in ns] for s in strategies]

    for title, cell in (
            ("Top-1 accuracy", lambda s, n: _fmt(st[(s, n)])),
            ("Macro (class-averaged) accuracy", lambda s, n: _fmt(stm[(s, n)])),
            ("Pseudo-sample bytes per encounter (x and P, plus explicit queries)",
             lambda s, n: f"{byt[(s, n)]:.0f}")):
        lines += ["", f"## {title}", "", *markdown_table(head, by_n(cell))]
    verdicts = [[text, rule, "**" + ("not run" if ok is None else
                                     ("supported" if ok else "not supported")) + "**", detail]
                for text, rule, ok, detail in claims(rows)]
    lines += ["", "## The paper's claims (Sec. V-B) against this run", "",
              *markdown_table(["claim", "our test", "verdict", "numbers"], verdicts)]
    lines += ours_vs_entropy(st, byt, ns)
    path.write_text("\n".join(lines) + "\n")


def ours_vs_entropy(st: dict, byt: dict, ns: list[int]) -> list[str]:
    """Our strategies against Entropy at equal N (k-hot answers: equal bytes too)."""
    ours = sorted({s for s, _ in st if s not in PAPER})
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
             *markdown_table(
                 ["strategy", "N", "P encoding", "bytes / pseudo-sample", "top-1"],
                 [[key[0], str(key[1]), key[2], f"{mean(byt[key]):.0f}",
                   _fmt((mean(acc[key]), sd(acc[key])))]
                  for key in sorted(acc, key=lambda k: (k[0], k[1], -mean(byt[k])))])]
    path.write_text("\n".join(lines) + "\n")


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
             *markdown_table(
                 ["strategy"] + [f"{b} B" for b in budgets],
                 [[s] + [f"{_fmt((mean(acc[(s, b)]), sd(acc[(s, b)])))} "
                         f"(N≈{mean(used[(s, b)]):.1f})" if (s, b) in acc else "-"
                         for b in budgets] for s in strategies])]
    path.write_text("\n".join(lines) + "\n")
