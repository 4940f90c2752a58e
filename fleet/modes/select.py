"""The mode of a scenario, and the robots it would start (planned without a run)."""

from __future__ import annotations

from pathlib import Path

from agents.config import RobotConfig
from fleet.modes.ccl.mode import CclMode
from fleet.modes.dsi.mode import DsiMode
from fleet.modes.living.mode import LivingMode
from fleet.run.context import Mode, Planning
from fleet.run.members import assign_members
from fleet.scenario import Scenario
from fleet.scenario.conditions import Condition, conditions


def make_mode(sc: Scenario, only: list[Condition] | None = None) -> Mode:
    """The scenario's mode: CCL conditions (all, or `only` these), DSI or the living fleet."""
    if sc.mode == "dsi":
        return DsiMode()
    if sc.mode == "living":
        return LivingMode()
    return CclMode(only if only is not None else conditions(sc))


def planned_configs(sc: Scenario, run_id: str, out_dir: Path) -> list[RobotConfig]:
    """The robots `fleet up` would spawn for this scenario and run id, with their configs
    (nothing is started; the hub endpoint is empty): replays and views rebuild a run with it."""
    groups = make_mode(sc).groups(Planning(sc, run_id, out_dir))
    assign_members(groups)
    return [c for g in groups for c in [*g.robots, *g.later]]
