"""Who is who in a CCL run: robot ids, their sessions, one group of robots per scenario j."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from agents.config import RobotConfig
from bus_sim.world import World
from fleet.run.context import SUPERVISOR, Group
from fleet.scenario import Scenario
from fleet.scenario.conditions import Condition
from fleet.scenario.ids import robot_ids, sweep_prefix

if TYPE_CHECKING:
    from fleet.run.context import PlanContext


def plan_sessions(sc: Scenario, world: World, scenario: int | None = None,
                  prefix: str = "") -> dict[str, str]:
    """Model i of scenario j learns training session (6i + j) mod 25 (paper Sec. V-A (3))."""
    j = sc.ccl.scenario if scenario is None else scenario
    dates = world.training_dates
    return {rid: dates[(6 * i + j) % len(dates)]
            for i, rid in enumerate(robot_ids(sc.ccl.teachers, prefix))}


def group_prefix(sc: Scenario, j: int) -> str:
    """A single-condition run keeps the plain robot ids; a sweep prefixes them with `j<j>-`."""
    return sweep_prefix(sc.sweep is not None, j)


@dataclass(frozen=True)
class PlannedRobot:
    """One robot of the plan: its id, role, model id i, session date and scenario j."""

    robot: str
    role: str
    index: int
    session: str
    scenario: int


def planned_robots(sc: Scenario, conds: list[Condition],
                   world: World | None = None) -> dict[int, list[PlannedRobot]]:
    """Scenario j -> its student and teachers, for every j the conditions use (no run needed:
    audits and views rebuild the plan of a recording with it)."""
    world = world or World(sc.world, seed=sc.seed)
    plan = {}
    for j in dict.fromkeys(c.scenario for c in conds):
        sessions = plan_sessions(sc, world, j, group_prefix(sc, j))
        plan[j] = [PlannedRobot(rid, "student" if i == 0 else "teacher", i, date, j)
                   for i, (rid, date) in enumerate(sessions.items())]
    return plan


def plan_groups(run: PlanContext, conds: list[Condition]) -> list[Group]:
    """One group per scenario j: its student and teachers, and the conditions they serve."""
    sc = run.sc
    groups = []
    for j, robots in planned_robots(sc, conds).items():
        cfgs = [run.robot_config(r.robot, r.role, r.index, r.session, scenario=j)
                for r in robots]
        arm_self_kills(sc, cfgs, group_prefix(sc, j))
        driver = f"{SUPERVISOR}-j{j}" if sc.sweep is not None else SUPERVISOR
        groups.append(Group(driver, cfgs, [c for c in conds if c.scenario == j]))
    return groups


def arm_self_kills(sc: Scenario, cfgs: list[RobotConfig], prefix: str) -> None:
    """A mid-transfer kill is armed inside the teacher itself (it dies on the query)."""
    for f in sc.faults:
        if f.kind == "kill" and f.mid_transfer:
            target = f.robot or f"{prefix}teacher{f.stage}"
            for cfg in cfgs:
                if cfg.robot == target:
                    cfg.params["kill_on_program_stage"] = f.stage


def student(group: Group) -> str:
    return group.robots[0].robot


def teachers(group: Group) -> list[str]:
    return [r.robot for r in group.robots[1:]]
