"""`fleet up`: pick the scenario's mode, set up the terminal (and Rerun) view, run the fleet."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from agents.config import RobotConfig
from fleet.progress import Progress
from fleet.run import Driver, FleetRun, Mode
from fleet.run_types import EXIT_INVALID
from fleet.scenario import Condition, Scenario, conditions
from protocol import keys


def make_mode(sc: Scenario, only: list[Condition] | None = None) -> Mode:
    """The scenario's mode: CCL conditions (all, or `only` these) or the DSI fleet."""
    if sc.mode == "dsi":
        from fleet.dsi.mode import DsiMode

        return DsiMode()
    if sc.mode == "fleet":
        from fleet.live.mode import LiveMode

        return LiveMode()
    from fleet.ccl.mode import CclMode

    return CclMode(only if only is not None else conditions(sc))


def planned_configs(sc: Scenario, text: str, run_id: str, out_dir: Path) -> list[RobotConfig]:
    """The robots `fleet up` would spawn for this scenario and run id, with their configs
    (nothing is started; the hub endpoint is empty): replays and views rebuild a run with it."""
    run = FleetRun(sc, text, out_dir, make_mode(sc), run_id=run_id, quiet=True)
    return [c for g in run.mode.groups(run) for c in g.robots]


def invalid(sc: Scenario, run_id: str | None) -> list[str]:
    """What makes this scenario unrunnable beyond its schema (checked before anything starts)."""
    problems = []
    if run_id is not None:
        try:
            keys.check_id(run_id, "run id")
        except ValueError as e:
            problems.append(str(e))
    if sc.mode == "dsi":
        from fleet.dsi.plan import size_check

        problems += size_check(sc)
    if sc.mode == "fleet" and (sc.faults or sc.sweep is not None):
        problems.append("a living fleet (mode 'fleet') takes its events in [fleet] events, "
                        "not [[faults]] or [sweep]")
    return problems


def up(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
       quiet: bool = False, only: list[Condition] | None = None,
       rerun: Literal["off", "spawn", "save"] = "off", rerun_file: Path | None = None,
       command: str = "fleet up", driver: Driver | None = None) -> int:
    """Run a scenario end to end (every condition, or `only` these); return the exit code."""
    progress = Progress(quiet=quiet)
    problems = invalid(sc, run_id)
    if problems:
        for msg in problems:
            progress.console.print(f"[red]fleet: invalid run[/]: {msg}")
        return EXIT_INVALID
    run = FleetRun(sc, text, out_dir, make_mode(sc, only), run_id=run_id, progress=progress,
                   driver=driver, command=command)
    if rerun != "off":
        from fleet.rerun_live import open_view

        progress.view = open_view(run.run_id, rerun, rerun_file, progress.warn)
    return run.execute()
