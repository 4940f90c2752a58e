"""The paper's CCL claims (Sec. V-B, abstract) as tests on sweep rows; the statistics they read."""

# Each rule was written before the runs it judges; a verdict is on the means over seeds x
# scenarios (the tables show the sd next to them). A claim whose strategies did not run is
# "not run", never dropped. The sweep's summary (fleet up) and the science run's reports
# (studies.ccl.report) judge with these same rules.

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from statistics import mean, stdev

from agents.learning.ccl.registry import MIXUP_FAMILY, PAPER_STRATEGIES, PRIOR_FAMILY

# The paper's strategies with every reading of Prior and Mixup (the named variants).
FAMILIES = {"prior": PRIOR_FAMILY, "mixup": MIXUP_FAMILY}
PAPER_READINGS = tuple(r for s in PAPER_STRATEGIES for r in FAMILIES.get(s, (s,)))
STEP_DOWN = 0.02  # "improves with N": largest fall allowed from one N to the next

Stats = dict[tuple[str, int], tuple[float, float, int]]


def sd(xs: list[float]) -> float:
    """Sample standard deviation (0 for a single value)."""
    return stdev(xs) if len(xs) > 1 else 0.0


def stats(rows: list[dict], key: str = "accuracy", stage: int | None = None) -> Stats:
    """(strategy, n) -> (mean, sd, count) of `key` at `stage` (default: the last)."""
    if not rows:
        return {}
    st = max(r["stage"] for r in rows) if stage is None else stage
    groups: dict[tuple[str, int], list[float]] = defaultdict(list)
    for r in rows:
        if r["stage"] == st:
            groups[(r["strategy"], r["n"])].append(float(r[key]))
    return {k: (mean(v), sd(v), len(v)) for k, v in sorted(groups.items())}


def mean_bytes(rows: list[dict]) -> dict[tuple[str, int], float]:
    """(strategy, n) -> mean bytes of an encounter (pseudo-samples and explicit queries)."""
    groups: dict[tuple[str, int], list[int]] = defaultdict(list)
    for r in rows:
        if r["stage"] > 0:
            groups[(r["strategy"], r["n"])].append(int(r["bytes"]) + int(r["query_bytes"]))
    return {k: mean(v) for k, v in groups.items()}


Claim = tuple[str, str, bool | None, str]


def claims(rows: list[dict]) -> list[Claim]:
    """Every claim with its rule, verdict (True / False / None = not run) and numbers."""
    st, byt = stats(rows), mean_bytes(rows)
    stage0 = stats(rows, stage=0)
    ns = sorted({n for _, n in st})
    have = {s for s, _ in st}
    out: list[Claim] = []
    if not ns:
        return out

    def acc(s: str, n: int) -> float:
        return st[(s, n)][0]

    def avg(s: str) -> float:
        return mean(acc(s, n) for n in ns if (s, n) in st)

    def claim(text: str, rule: str, needs: tuple[str, ...],
              test: Callable[[], tuple[bool, str]]) -> None:
        if not set(needs) <= have:
            out.append((text, rule, None, f"not run (needs {', '.join(needs)})"))
            return
        ok, detail = test()
        out.append((text, rule, bool(ok), detail))

    paper = [s for s in PAPER_READINGS if s in have]
    top, small = ns[-1], ns[:2]
    claim("Replay performs best", f"Replay has the highest mean top-1 of the paper's "
          f"strategies (every reading) at the largest N ({top})", ("replay",),
          lambda: (all(acc("replay", top) >= acc(s, top) for s in paper),
                   ", ".join(f"{s} {acc(s, top):.3f}" for s in paper)))
    claim("US performs worst", "US has the lowest mean top-1 of the paper's strategies at "
          "every N", ("us",),
          lambda: (all(acc("us", n) <= min(acc(s, n) for s in paper) for n in ns),
                   "; ".join(f"N={n}: US {acc('us', n):.3f}, min of others "
                             f"{min(acc(s, n) for s in paper if s != 'us'):.3f}" for n in ns)))
    priors = [p for p in PRIOR_FAMILY if p in have]
    claim("RR is surprisingly good", "RR, averaged over N, beats US and every Prior reading",
          ("rr", "us", "prior"),
          lambda: (all(avg("rr") > avg(s) for s in ["us", *priors]),
                   f"RR {avg('rr'):.3f}, US {avg('us'):.3f}, "
                   + ", ".join(f"{p} {avg(p):.3f}" for p in priors)))
    claim("Entropy ≥ RR, especially at small N", "mean top-1 of Entropy ≥ RR at the two "
          f"smallest N ({', '.join(map(str, small))})", ("entropy", "rr"),
          lambda: (all(acc("entropy", n) >= acc("rr", n) for n in small),
                   "; ".join(f"N={n}: Entropy {acc('entropy', n):.3f}, RR {acc('rr', n):.3f}"
                             for n in small)))
    for mx in [m for m in MIXUP_FAMILY if m in have] or ["mixup-rr"]:
        claim(f"Mixup close to Replay at a fraction of its cost ({mx})",
              f"at N={top}: {mx}'s top-1 within 0.05 of Replay's and its bytes at most half "
              "of Replay's", (mx, "replay"),
              lambda mx=mx: (acc("replay", top) - acc(mx, top) <= 0.05
                             and byt[(mx, top)] <= 0.5 * byt[("replay", top)],
                             f"{mx} {acc(mx, top):.3f} vs Replay {acc('replay', top):.3f}; "
                             f"bytes per stage {byt[(mx, top)]:.0f} vs "
                             f"{byt[('replay', top)]:.0f}"))
    for p in priors or ["prior"]:
        claim(f"Prior performs poorly ({p})", f"{p}, averaged over N, is below RR and Entropy",
              (p, "rr", "entropy"),
              lambda p=p: (avg(p) < avg("rr") and avg(p) < avg("entropy"),
                           f"{p} {avg(p):.3f}, RR {avg('rr'):.3f}, "
                           f"Entropy {avg('entropy'):.3f}"))
    out.append(_improves_with_n(st, ns, sorted(have)))
    out.append(_beats_stage0(st, stage0, ns, sorted(have)))
    return out


def _improves_with_n(st: Stats, ns: list[int], strategies: list[str]) -> Claim:
    rule = (f"for every strategy: mean top-1 at the largest N ({ns[-1]}) > at the smallest "
            f"({ns[0]}), and no fall of more than {STEP_DOWN} from one N to the next")
    if len(ns) < 2:
        return ("Accuracy improves with N for all strategies", rule, None, "one N only")
    bad = []
    for s in strategies:
        a = [st[(s, n)][0] for n in ns if (s, n) in st]
        if len(a) < 2 or not (a[-1] > a[0]
                              and all(y >= x - STEP_DOWN for x, y in zip(a, a[1:], strict=False))):
            bad.append(f"{s} ({' → '.join(f'{x:.3f}' for x in a)})")
    return ("Accuracy improves with N for all strategies", rule, not bad,
            "all do" if not bad else "fails for " + "; ".join(bad))


def _beats_stage0(st: Stats, stage0: Stats, ns: list[int], strategies: list[str]) -> Claim:
    rule = "mean top-1 after the third teacher > the stage-0 student's, for every strategy and N"
    base = [v[0] for v in stage0.values()]
    if not base:
        return ("CCL beats the stage-0 student", rule, None, "no stage-0 rows")
    s0 = mean(base)
    bad = [f"{s} N={n} {st[(s, n)][0]:.3f}" for s in strategies for n in ns
           if (s, n) in st and st[(s, n)][0] <= s0]
    cells = sum((s, n) in st for s in strategies for n in ns)
    return ("CCL beats the stage-0 student", rule, not bad,
            f"stage 0: {s0:.3f}; " + (f"all {cells} cells above" if not bad else
                                      f"{len(bad)} of {cells} cells not above: "
                                      + ", ".join(bad)))
