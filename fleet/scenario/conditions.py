"""A scenario's conditions (strategy × N × scenario j × budget × encoding) and `--only`."""

from __future__ import annotations

from dataclasses import dataclass

from fleet.scenario import Scenario, ScenarioError
from recordings.files import short


@dataclass(frozen=True)
class Condition:
    """One row group of the results: a strategy, an N and a scenario j."""

    strategy: str
    n: int
    scenario: int
    budget: int = 0  # bytes the encounter's window can carry; 0 = the scenario's link
    p_enc: str = ""  # wire encoding of P(y|x); "" = the scenario's [ccl] p_enc


def needed_strategies(sc: Scenario) -> list[str]:
    """The query strategies the scenario's teachers (a living fleet's robots) must answer."""
    if sc.mode == "living":
        return [sc.living.strategy]
    if sc.mode == "dsi":
        return []
    return list(dict.fromkeys(c.strategy for c in conditions(sc)))


def conditions(sc: Scenario) -> list[Condition]:
    """Every condition of the scenario, scenario-major (robots are built once per j)."""
    if sc.sweep is None:
        return [Condition(sc.ccl.strategy, sc.ccl.n, sc.ccl.scenario)]
    return [Condition(s, n, j, b, e) for j in sc.sweep.scenarios for s in sc.sweep.strategies
            for n in sc.sweep.n for b in (sc.sweep.budgets_bytes or [0])
            for e in (sc.sweep.p_encs or [""])]


def parse_only(spec: str) -> dict[str, set[str]]:
    """`strategy=rr,n=10,scenario=0` (a key may repeat: `n=5,n=10`) -> {key: values}."""
    out: dict[str, set[str]] = {}
    for part in (p.strip() for p in spec.split(",")):
        key, sep, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or key not in ("strategy", "n", "scenario", "budget", "p_enc") or not value:
            what = "an empty item" if not part else repr(short(part, 60))
            raise ScenarioError(f"--only: {what} is not KEY=VALUE with KEY in "
                                "strategy, n, scenario, budget, p_enc (nothing may be empty)")
        out.setdefault(key, set()).add(value)
    return out


def select(conds: list[Condition], only: dict[str, set[str]]) -> list[Condition]:
    picked = [c for c in conds
              if all(str(getattr(c, k)) in vals for k, vals in only.items())]
    if not picked:
        asked = ",".join(f"{k}={v}" for k, vals in only.items() for v in sorted(vals))
        raise ScenarioError(f"--only {short(asked, 200)} matches no condition of this scenario")
    for k, vals in only.items():  # a value that matches nothing would do nothing
        unused = sorted(v for v in vals if not any(str(getattr(c, k)) == v for c in conds))
        if unused:
            raise ScenarioError(f"--only {k}={short(unused[0], 60)} matches no condition of "
                                "this scenario")
    return picked
