"""The plugins a scenario names (strategies, policy, learner): which, in what version, and
whether this environment has them (a recording names its own; a replay checks them)."""

from __future__ import annotations

import json

from agents.learning.analytic.dsi_learner import LEARNERS
from agents.peer_policy import POLICIES
from agents.plugins import Registry
from fleet.scenario.conditions import needed_strategies
from fleet.scenario.schema import Scenario


def _strategies() -> Registry:
    # The strategies' registry loads torch: only when the scenario names strategies.
    from agents.learning.ccl.registry import STRATEGIES

    return STRATEGIES


def named(sc: Scenario) -> list[tuple[str, str]]:
    """(kind, name) of every strategy, policy and learner the scenario runs."""
    out = [("strategy", s) for s in needed_strategies(sc)]
    if sc.mode == "living":
        out.append(("policy", sc.living.policy))
    if sc.mode == "dsi":
        out.append(("learner", sc.dsi.learner))
    return out


def _registry(kind: str) -> Registry:
    return {"policy": POLICIES, "learner": LEARNERS}.get(kind) or _strategies()


def used(sc: Scenario) -> list[dict[str, str]]:
    """The installed plugins (not built-ins) the scenario runs: kind, name, package, version
    (what a run records in fleet.mcap's `fleet` metadata and results.json)."""
    out = []
    for kind, name in named(sc):
        p = _registry(kind).plugins().get(name)
        if p is not None and not p.builtin:
            out.append({"kind": kind, "name": name, "package": p.package,
                        "version": p.version})
    return out


def missing(recorded: str | None) -> tuple[list[str], list[str]]:
    """For a recording's `plugins` metadata (JSON, None if it has none): (problems: plugins
    it needs that are not installed here, notes: installed in another version)."""
    if not recorded:
        return [], []
    try:
        entries = json.loads(recorded)
        entries = [(str(e["kind"]), str(e["name"]), str(e["package"]), str(e["version"]))
                   for e in entries]
    except (ValueError, TypeError, KeyError) as e:
        return [f"its plugins record is unreadable: {e}"], []
    problems, notes = [], []
    for kind, name, package, version in entries:
        if kind not in ("strategy", "policy", "learner"):
            problems.append(f"it names a plugin of unknown kind {kind!r}")
            continue
        p = _registry(kind).plugins().get(name)
        if p is None:
            problems.append(f"it needs the {kind} plugin {name!r} ({package} {version}), "
                            f"not installed here: install {package} {version} and replay")
        elif (p.package, p.version) != (package, version):
            notes.append(f"note: {kind} {name!r} was {package} {version}, here it is "
                         f"{p.package} {p.version}")
    return problems, notes
