"""`fleet up`: pick the scenario's mode, set up the terminal (and Rerun) view, run the fleet."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

from bus_sim.zenoh_config import SECRET_ENV, Credentials
from fleet.progress import Progress
from fleet.run import FleetRun
from fleet.run_types import EXIT_INVALID, Driver, Mode
from fleet.scenario import Condition, Scenario, conditions
from protocol import keys
from recordings.files import short


def make_mode(sc: Scenario, only: list[Condition] | None = None) -> Mode:
    """The scenario's mode: CCL conditions (all, or `only` these) or the DSI fleet."""
    if sc.mode == "dsi":
        from fleet.dsi.mode import DsiMode

        return DsiMode()
    from fleet.ccl.mode import CclMode

    return CclMode(only if only is not None else conditions(sc))


def invalid(sc: Scenario, run_id: str | None) -> list[str]:
    """What makes this scenario unrunnable beyond its schema (checked before anything starts)."""
    problems = []
    try:
        creds = Credentials.from_env()
        if creds is not None:
            creds.check()
    except ValueError as e:
        problems.append(f"${SECRET_ENV}: {e}")
    if run_id is not None:
        try:
            keys.check_id(run_id, "run id")
        except ValueError as e:
            problems.append(short(str(e), 300))
    if sc.mode == "dsi":
        from fleet.dsi.plan import size_check

        problems += size_check(sc)
    return problems


def up(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
       quiet: bool = False, only: list[Condition] | None = None,
       rerun: Literal["off", "spawn", "save"] = "off", rerun_file: Path | None = None,
       command: str = "fleet up", driver: Driver | None = None, force: bool = False) -> int:
    """Run a scenario end to end (every condition, or `only` these); return the exit code."""
    progress = Progress(quiet=quiet)
    problems = invalid(sc, run_id)
    if problems:
        for msg in problems:  # said even with --quiet: it is why nothing ran
            print(f"fleet: invalid run: {msg}", file=sys.stderr)
        return EXIT_INVALID
    run = FleetRun(sc, text, out_dir, make_mode(sc, only), run_id=run_id, progress=progress,
                   driver=driver, command=command, force=force)
    if rerun != "off":
        from recordings.rerun_view import FleetView

        progress.view = FleetView(run.run_id, save=rerun_file if rerun == "save" else None,
                                  spawn=rerun == "spawn")
    return run.execute()
