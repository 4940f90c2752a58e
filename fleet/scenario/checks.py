"""Scenario settings that are valid alone but would do nothing in this scenario: refused.

A fault or an encounter for a stage the run never reaches, a fault naming a robot the run does
not have, a field of a fault kind that does not read it, a table of the other mode, an S2
pattern the world does not define: each would be silently ignored (or fail only after training,
or as a traceback of `fleet check`), so `fleet check` refuses it with its key.
"""

from __future__ import annotations

from collections.abc import Sequence

from fleet.scenario.ids import robot_ids, sweep_prefix
from fleet.scenario.schema import Scenario
from recordings.files import short

Problem = tuple[Sequence[int | str], str]

# Which fault kinds read which optional fields (the others would ignore them).
FIELD_KINDS = {"robot": ("kill", "stop", "restart"), "after_s": ("kill", "stop"),
               "mid_transfer": ("kill",), "loss": ("drop",)}
CCL_ONLY = ("sweep", "link", "encounters")


def does_nothing(sc: Scenario) -> list[Problem]:
    """Every setting of `sc` that the run would ignore, with its key path."""
    problems: list[Problem] = []
    given = sc.model_fields_set
    if sc.mode == "living":  # a living fleet reads [living] (and [learning], [world], ...)
        return [((t,), f"[{t}] does nothing in a living fleet (mode = 'living'); its events "
                 "are [living] events") for t in (*CCL_ONLY, "ccl", "dsi", "faults")
                if t in given and getattr(sc, t)]
    if "living" in given:
        problems.append((("living",), "[living] does nothing unless mode = 'living'"))
    if sc.mode == "dsi":
        problems += [((t,), f"[{t}] does nothing in a DSI run (mode = 'dsi')")
                     for t in CCL_ONLY if t in given and getattr(sc, t)]
    elif "dsi" in given:
        problems.append((("dsi",), "[dsi] does nothing in a CCL run (set mode = 'dsi')"))
    patterns = len(sc.world.s2_patterns)
    if sc.mode == "dsi" and sc.dsi.pattern > patterns:  # else the world fails on it (size_check)
        problems.append((("dsi", "pattern"), f"S2 pattern {sc.dsi.pattern} does not exist: the "
                         f"world has {patterns} ([world] s2_patterns)"))
    last = sc.dsi.units if sc.mode == "dsi" else sc.ccl.teachers
    what = ("teachers (stage s meets teacher s)" if sc.mode != "dsi" else
            "sessions" if sc.dsi.shards == 1 else "units of work (sessions x shards)")
    seen: set[int] = set()
    for i, e in enumerate(sc.encounters):
        if e.stage > last:
            problems.append((("encounters", i, "stage"), f"stage {e.stage} does not exist: "
                             f"the run has {last} {what}"))
        if e.stage in seen:
            problems.append((("encounters", i, "stage"), f"a second link for stage {e.stage} "
                             "(only the first would be used)"))
        seen.add(e.stage)
    robots = _robots(sc)
    for i, f in enumerate(sc.faults):
        if f.stage > last:
            problems.append((("faults", i, "stage"), f"stage {f.stage} does not exist: the run "
                             f"has {last} {what}"))
        for name, kinds in FIELD_KINDS.items():
            if name in f.model_fields_set and f.kind not in kinds:
                problems.append((("faults", i, name), f"a {f.kind!r} fault does not use "
                                 f"{name} (only {', '.join(kinds)} do)"))
        if f.kind == "restart" and sc.dsi.topology != "star" and \
                f.robot in (None, "aggregator"):
            problems.append((("faults", i, "kind"), "restart applies to the aggregator or a "
                             "node, and a p2p DSI run has no aggregator: name a node"))
        if f.kind == "kill" and f.mid_transfer and f.after_s:
            problems.append((("faults", i, "after_s"), "a mid_transfer kill happens when the "
                             "teacher receives the program, not after a delay"))
        if f.robot is not None and f.kind in ("kill", "stop"):
            problems += _robot_problem(sc, i, f.robot, f.kind, f.mid_transfer, robots)
    return problems


def _robots(sc: Scenario) -> dict[str, str]:
    """Robot id -> role of the fleet a fault can hit (the first scenario j's in a sweep)."""
    if sc.mode == "dsi":
        return {}
    scenarios = sc.sweep.scenarios if sc.sweep is not None else [sc.ccl.scenario]
    ids = robot_ids(sc.ccl.teachers, sweep_prefix(sc.sweep is not None, scenarios[0]))
    return {rid: "student" if k == 0 else "teacher" for k, rid in enumerate(ids)}


def _robot_problem(sc: Scenario, i: int, robot: str, kind: str, mid_transfer: bool,
                   robots: dict[str, str]) -> list[Problem]:
    loc = ("faults", i, "robot")
    if sc.sweep is not None and len(sc.sweep.scenarios) > 1:
        return [(loc, "faults hit the first condition of every scenario j, whose fleets have "
                 "different robot ids: leave robot unset (the stage's teacher)")]
    if robot not in robots:
        return [(loc, f"no robot {short(robot, 60)!r} in this run; its robots are "
                 f"{', '.join(robots)}")]
    if kind == "kill" and mid_transfer and robots[robot] != "teacher":
        return [(loc, f"a mid_transfer kill needs a teacher (it dies on receiving the "
                 f"program); {robot} is the {robots[robot]}")]
    return []
