"""`fleet up`: pick the scenario's mode, set up the terminal (and Rerun) view, run the fleet."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Literal

from bus_sim.identity import SECRET_ENV, FleetSecret
from fleet.modes.select import make_mode
from fleet.run.context import EXIT_INVALID, Driver
from fleet.run.lifecycle import FleetRun
from fleet.scenario import Scenario
from fleet.scenario.conditions import Condition
from fleet.view.terminal import Progress
from protocol import keys
from recordings.files import RECORDING_CAP, InputFileError, check_regular, short


def invalid(sc: Scenario, run_id: str | None) -> list[str]:
    """What makes this scenario unrunnable beyond its schema (checked before anything starts)."""
    problems = _world_files(sc)
    if problems:
        return problems  # the size check below would build the world from them
    try:
        FleetSecret.from_env()
    except ValueError as e:
        problems.append(f"${SECRET_ENV}: {e}")
    if run_id is not None:
        try:
            keys.check_id(run_id, "run id")
        except ValueError as e:
            problems.append(short(str(e), 300))
    if sc.mode == "dsi":
        from fleet.modes.dsi.plan import size_check

        problems += size_check(sc)
    return problems


def _world_files(sc: Scenario) -> list[str]:
    """The world's data files must be there before robots try to build it from them."""
    w = sc.world
    if w.source == "features" and w.features_path:
        try:
            check_regular(w.features_path, RECORDING_CAP, "[world] features_path")
        except InputFileError as e:
            return [str(e)]
    if w.source == "nclt" and w.nclt_root and not Path(w.nclt_root).is_dir():
        return [f"[world] nclt_root {short(w.nclt_root)} is not a folder"]
    return []


def up(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
       quiet: bool = False, only: list[Condition] | None = None,
       rerun: Literal["off", "spawn", "save"] = "off", rerun_file: Path | None = None,
       command: str = "fleet up", driver: Driver | None = None, force: bool = False,
       connect: str | None = None, tls_ca: str = "") -> int:
    """Run a scenario end to end (every condition, or `only` these); return the exit code."""
    progress = Progress(quiet=quiet)
    problems = invalid(sc, run_id)
    if rerun == "save" and rerun_file is not None:
        problems += _output_file_problems(rerun_file, "--rerun-save", force)
    if connect is not None:
        from fleet.run.attach import connect_problems

        problems += connect_problems(connect, tls_ca)
    if problems:
        for msg in problems:  # said even with --quiet: it is why nothing ran
            print(f"fleet: invalid run: {msg}", file=sys.stderr)
        return EXIT_INVALID
    attach = None
    if connect is not None:  # a hub someone else runs (fleet hub); robots already on it
        from fleet.run.attach import Attach

        attach = Attach(connect, tls_ca)
    run = FleetRun(sc, text, out_dir, make_mode(sc, only), run_id=run_id, progress=progress,
                   driver=driver, command=command, force=force, attach=attach)
    if rerun != "off":
        def view() -> None:  # once the run folder is claimed: a refused run writes nothing
            from fleet.view.live import open_view

            progress.view = open_view(run.run_id, rerun, rerun_file, progress.warn,
                                      dsi=sc.mode == "dsi",
                                      run_mode="sweep" if sc.sweep is not None else sc.mode)

        run.on_start = view
    return run.execute()


def _output_file_problems(path: Path, what: str, force: bool) -> list[str]:
    """A file the run will write: its folder must exist, and it must not hold anything
    already (unless `force`, for a regular file)."""
    name = short(str(path))
    if not path.parent.is_dir():
        return [f"{what} {name}: folder {short(str(path.parent))} does not exist"]
    if path.exists() and not (force and path.is_file()):
        return [f"{what} {name} exists; choose a new file (or --force to overwrite a file)"]
    return []
