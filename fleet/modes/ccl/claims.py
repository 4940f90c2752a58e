"""The paper's CCL claims (Sec. V-B, abstract) as tests on sweep rows; the statistics they read."""

# Each rule was written before the runs it judges. Every strategy of a sweep meets the same
# teachers from the same stage-0 student (common random numbers: docs/ccl.md "Determinism"),
# so a comparison is judged on the PAIRED differences, one per student (seed x scenario j),
# with the rule of `Paired.sign` (written once, here): a difference is decided when the 95 %
# t-interval of its mean excludes 0 and |mean| >= MARGIN, else it is a tie. A claim is
# "supported" when every comparison it needs is decided its way, "not supported" when one is
# decided against it, and "tie" otherwise; "not run" when its strategies did not run, never
# dropped. The sweep's summary (fleet up) and the science run's reports (studies.ccl.report)
# judge with these same rules.

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from statistics import mean, stdev

from scipy import stats as sps

from agents.learning.ccl.registry import MIXUP_FAMILY, PAPER_STRATEGIES, PRIOR_FAMILY

# The paper's strategies with every reading of Prior and Mixup (the named variants).
FAMILIES = {"prior": PRIOR_FAMILY, "mixup": MIXUP_FAMILY}
PAPER_READINGS = tuple(r for s in PAPER_STRATEGIES for r in FAMILIES.get(s, (s,)))
STEP_DOWN = 0.02  # "improves with N": largest fall allowed from one N to the next
# A paired difference below this is a tie even when its interval excludes 0: 0.01 of top-1 is
# the size of effects that are not the method's (the distillation budget 200 -> 100 steps moved
# every strategy's mean by <= 0.0064, another machine's BLAS kernels single cells by up to
# 0.033 and means by <= 0.0002; the replay tolerance is 0.01: docs/ccl.md, docs/recordings.md).
MARGIN = 0.01
CONFIDENCE = 0.95  # two-sided t-interval of the mean paired difference
VERDICTS = ("supported", "not supported", "tie", "not run")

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


Student = tuple[int, int]  # (seed, scenario j): the unit of pairing


@dataclass(frozen=True)
class Paired:
    """The paired differences a - b over the students both ran: n, mean, the CONFIDENCE
    t-interval of the mean (infinite for n < 2), wins (students with a > b) and t."""

    a: str
    b: str
    n: int
    mean: float
    lo: float
    hi: float
    wins: int
    t: float
    margin: float = MARGIN

    @property
    def sign(self) -> int:
        """+1 (a above b) / -1 (a below b) when decided, 0 for a tie: the interval contains 0
        or |mean| < margin (the one tie rule of every claim)."""
        if self.lo > 0 and self.mean >= self.margin:
            return 1
        if self.hi < 0 and self.mean <= -self.margin:
            return -1
        return 0

    def text(self) -> str:
        t = f"{self.t:.1f}" if math.isfinite(self.t) else "-"
        return (f"{self.a} − {self.b} {self.mean:+.3f} [{self.lo:+.3f}, {self.hi:+.3f}], "
                f"{self.wins}/{self.n} wins, t = {t}")


def paired(a: str, b: str, da: dict[Student, float], db: dict[Student, float], *,
           margin: float = MARGIN) -> Paired:
    """The paired comparison of two per-student values (students in both)."""
    keys = sorted(set(da) & set(db))
    d = [da[k] - db[k] for k in keys]
    n = len(d)
    if n == 0:
        return Paired(a, b, 0, math.nan, -math.inf, math.inf, 0, math.nan, margin)
    m = mean(d)
    if n < 2:
        return Paired(a, b, 1, m, -math.inf, math.inf, int(d[0] > 0), math.nan, margin)
    se = stdev(d) / math.sqrt(n)
    half = float(sps.t.ppf(0.5 + CONFIDENCE / 2, n - 1)) * se
    t = m / se if se > 0 else (math.copysign(math.inf, m) if m else 0.0)
    return Paired(a, b, n, m, m - half, m + half, sum(x > 0 for x in d), t, margin)


def per_student(rows: list[dict], key: str = "accuracy", stage: int | None = None
                ) -> dict[tuple[str, int], dict[Student, float]]:
    """(strategy, n) -> {(seed, scenario): `key` at `stage` (default: the last)}."""
    if not rows:
        return {}
    st = max(r["stage"] for r in rows) if stage is None else stage
    out: dict[tuple[str, int], dict[Student, float]] = defaultdict(dict)
    for r in rows:
        if r["stage"] == st:
            out[(r["strategy"], r["n"])][(int(r.get("seed", 0)), int(r["scenario"]))] = float(
                r[key])
    return dict(out)


def over_n(ps: dict[tuple[str, int], dict[Student, float]], s: str, ns: list[int]
           ) -> dict[Student, float]:
    """A strategy's per-student value averaged over N (students that ran every N)."""
    cells = [ps[(s, n)] for n in ns if (s, n) in ps]
    if not cells:
        return {}
    keys = set.intersection(*(set(c) for c in cells))
    return {k: mean(c[k] for c in cells) for k in keys}


def verdict(comparisons: Iterable[Paired], want: int = 1) -> str:
    """`supported` when every comparison is decided `want`'s way, `not supported` when one is
    decided against it, else `tie`."""
    signs = [c.sign * want for c in comparisons]
    if any(x < 0 for x in signs):
        return "not supported"
    return "supported" if signs and all(x > 0 for x in signs) else "tie"


def describe(comparisons: list[Paired], want: int = 1, limit: int = 6) -> str:
    """Against and tied comparisons in full (at most `limit` of each, then a count), and the
    closest decided one: what a verdict rests on."""
    against = [c for c in comparisons if c.sign * want < 0]
    ties = [c for c in comparisons if c.sign == 0]
    won = sorted((c for c in comparisons if c.sign * want > 0), key=lambda c: want * c.lo)
    n = max((c.n for c in comparisons), default=0)
    parts = [f"{len(comparisons)} paired comparison{'s' if len(comparisons) != 1 else ''}, "
             f"n = {n} students: {len(comparisons) - len(against) - len(ties)} decided its "
             f"way, {len(ties)} tie{'s' if len(ties) != 1 else ''}, {len(against)} against"]
    for label, cs in (("against", against), ("tie", ties)):
        if cs:
            more = f"; … {len(cs) - limit} more" if len(cs) > limit else ""
            parts.append(f"{label}: " + "; ".join(c.text() for c in cs[:limit]) + more)
    if won:
        parts.append("closest decided: " + won[0].text())
    return ". ".join(parts)


Claim = tuple[str, str, str, str]


def claims(rows: list[dict]) -> list[Claim]:
    """Every claim with its rule, verdict (one of VERDICTS) and its paired numbers."""
    st, byt = stats(rows), mean_bytes(rows)
    ps, ps0 = per_student(rows), per_student(rows, stage=0)
    ns = sorted({n for _, n in st})
    have = {s for s, _ in st}
    out: list[Claim] = []
    if not ns:
        return out

    def acc(s: str, n: int) -> float:
        return st[(s, n)][0]

    def pair(a: str, b: str, n: int) -> Paired:
        return paired(f"{a}@{n}", f"{b}@{n}", ps[(a, n)], ps[(b, n)])

    def pair_avg(a: str, b: str) -> Paired:
        return paired(a, b, over_n(ps, a, ns), over_n(ps, b, ns))

    def claim(text: str, rule: str, needs: tuple[str, ...],
              test: Callable[[], tuple[str, str]]) -> None:
        if not set(needs) <= have:
            out.append((text, rule, "not run", f"not run (needs {', '.join(needs)})"))
            return
        v, detail = test()
        out.append((text, rule, v, detail))

    def judged(cs: list[Paired], want: int = 1, means: str = "") -> tuple[str, str]:
        return verdict(cs, want), (f"means: {means}. " if means else "") + describe(cs, want)

    paper = [s for s in PAPER_READINGS if s in have]
    top, small = ns[-1], ns[:2]
    claim("Replay performs best", f"Replay above each other paper strategy (every reading) at "
          f"the largest N ({top})", ("replay",),
          lambda: judged([pair("replay", s, top) for s in paper if s != "replay"],
                         means=", ".join(f"{s} {acc(s, top):.3f}" for s in paper)))
    claim("US performs worst", "US below each other paper strategy at every N", ("us",),
          lambda: judged([pair("us", s, n) for n in ns for s in paper if s != "us"], -1,
                         means="; ".join(f"N={n}: US {acc('us', n):.3f}, min of others "
                                         f"{min(acc(s, n) for s in paper if s != 'us'):.3f}"
                                         for n in ns)))
    priors = [p for p in PRIOR_FAMILY if p in have]

    def avg(s: str) -> float:
        return mean(acc(s, n) for n in ns if (s, n) in st)

    claim("RR is surprisingly good", "RR, averaged over N, above US and every Prior reading",
          ("rr", "us", "prior"),
          lambda: judged([pair_avg("rr", s) for s in ["us", *priors]],
                         means=f"RR {avg('rr'):.3f}, US {avg('us'):.3f}, "
                         + ", ".join(f"{p} {avg(p):.3f}" for p in priors)))
    claim("Entropy ≥ RR, especially at small N", "Entropy above RR at the two smallest N "
          f"({', '.join(map(str, small))})", ("entropy", "rr"),
          lambda: judged([pair("entropy", "rr", n) for n in small],
                         means="; ".join(f"N={n}: Entropy {acc('entropy', n):.3f}, RR "
                                         f"{acc('rr', n):.3f}" for n in small)))
    for mx in [m for m in MIXUP_FAMILY if m in have] or ["mixup-rr"]:
        claim(f"Mixup close to Replay at a fraction of its cost ({mx})",
              f"at N={top}: Replay − {mx} below 0.05 (paired, its interval wholly below) and "
              f"{mx}'s bytes at most half of Replay's", (mx, "replay"),
              lambda mx=mx: _mixup(pair("replay", mx, top), byt[(mx, top)],
                                   byt[("replay", top)]))
    for p in priors or ["prior"]:
        claim(f"Prior performs poorly ({p})", f"{p}, averaged over N, below RR and Entropy",
              (p, "rr", "entropy"),
              lambda p=p: judged([pair_avg(p, "rr"), pair_avg(p, "entropy")], -1,
                                 means=f"{p} {avg(p):.3f}, RR {avg('rr'):.3f}, "
                                 f"Entropy {avg('entropy'):.3f}"))
    out.append(_improves_with_n(ps, ns, sorted(have)))
    out.append(_beats_stage0(ps, ps0, ns, sorted(have)))
    return out


def _mixup(d: Paired, mixup_bytes: float, replay_bytes: float) -> tuple[str, str]:
    """Close (Replay − Mixup's interval wholly below 0.05) and cheap (bytes <= half)."""
    cheap = mixup_bytes <= 0.5 * replay_bytes
    v = ("not supported" if not cheap or d.lo >= 0.05 else "supported" if d.hi < 0.05
         else "tie")
    return v, f"{d.text()}; bytes per stage {mixup_bytes:.0f} vs {replay_bytes:.0f}"


def _improves_with_n(ps: dict[tuple[str, int], dict[Student, float]], ns: list[int],
                     strategies: list[str]) -> Claim:
    rule = (f"for every strategy: above at the largest N ({ns[-1]}) than at the smallest "
            f"({ns[0]}), and no decided fall of more than {STEP_DOWN} from one N to the next")
    text = "Accuracy improves with N for all strategies"
    if len(ns) < 2:
        return (text, rule, "not run", "one N only")
    rises, falls = [], []
    for s in strategies:
        have = [n for n in ns if (s, n) in ps]
        if len(have) < 2:
            continue
        rises.append(paired(f"{s}@{have[-1]}", f"{s}@{have[0]}", ps[(s, have[-1])],
                            ps[(s, have[0])]))
        falls += [paired(f"{s}@{b}", f"{s}@{a}", ps[(s, b)], ps[(s, a)], margin=STEP_DOWN)
                  for a, b in zip(have, have[1:], strict=False)]
    fell = [f for f in falls if f.sign < 0]
    v = "not supported" if fell else verdict(rises)
    detail = describe(rises) + (". decided falls: " + "; ".join(f.text() for f in fell)
                                if fell else ". no decided fall")
    return (text, rule, v, detail)


def _beats_stage0(ps: dict[tuple[str, int], dict[Student, float]],
                  ps0: dict[tuple[str, int], dict[Student, float]], ns: list[int],
                  strategies: list[str]) -> Claim:
    rule = "top-1 after the third teacher above the stage-0 student's, for every strategy and N"
    text = "CCL beats the stage-0 student"
    base: dict[Student, float] = {}
    for v in ps0.values():  # the stage-0 student is the same in every condition
        base.update(v)
    if not base:
        return (text, rule, "not run", "no stage-0 rows")
    cs = [paired(f"{s}@{n}", "stage 0", ps[(s, n)], base) for s in strategies for n in ns
          if (s, n) in ps]
    return (text, rule, verdict(cs), f"stage 0: {mean(base.values()):.3f}. " + describe(cs))
