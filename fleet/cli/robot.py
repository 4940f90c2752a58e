"""`fleet robot`: one robot of a scenario's plan as a long-lived service on any hub.

Its role, session and scenario j follow from its id in the plan `fleet up` would run
(`fleet.modes.select.planned_configs`), so a `fleet up --connect` of the same scenario and run
id can adopt it. It builds its world from the scenario and seed, serves until `control.shutdown` or
Ctrl-C, and writes its logs to DIR/robots/<id>.* on its own host. A robot whose id is
already alive in the run is refused before it trains (and again before it serves).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.cli.hub import identity_credentials
from fleet.cli.up import invalid
from fleet.deploy.client import HubClient
from fleet.deploy.launcher import robot_env, write_config
from fleet.modes.select import planned_configs
from fleet.run.context import EXIT_FAILED, EXIT_INVALID
from protocol import keys


def robot_command(scenario: str | None, robot: str, run: str, connect: str,
                  out: str | None = None, tls_ca: str = "") -> int:
    """Check everything, then become the robot (exec `python -m agents.run CONFIG`)."""
    lacking: set[str] = set()  # strategies the plan names that this host has no plugin for
    try:
        sc, text = scenario_mod.load(scenario, lacking=lacking)
    except scenario_mod.ScenarioError as e:
        print(f"fleet robot: {e}", file=sys.stderr)
        return EXIT_INVALID
    if lacking:
        print(f"fleet robot: note: no plugin here for strategy {', '.join(sorted(lacking))}: "
              f"{robot} answers it with unknown_program, and a fleet up --connect that needs "
              "it refuses this robot", file=sys.stderr)
    problems = invalid(sc, run)
    try:
        keys.check_id(robot, "robot id")
    except ValueError as e:
        problems.append(str(e))
    if problems:
        for p in problems:
            print(f"fleet robot: {p}", file=sys.stderr)
        return EXIT_INVALID
    folder = Path(out) if out else Path("runs") / run
    robots_dir = folder / "robots"
    planned = {c.robot: c for c in planned_configs(sc, run, folder)}
    if robot not in planned:
        print(f"fleet robot: scenario {sc.name!r} has no robot {robot!r}; its robots: "
              f"{', '.join(planned)}", file=sys.stderr)
        return EXIT_INVALID
    if (robots_dir / f"{robot}.mcap").exists():
        print(f"fleet robot: {robots_dir / (robot + '.mcap')} exists: a robot's folder holds "
              "one run of it; choose another --out", file=sys.stderr)
        return EXIT_INVALID
    creds = identity_credentials("fleet robot", robot)
    if creds is None:
        return EXIT_INVALID
    try:
        with HubClient(connect, creds, tls_ca=tls_ca, ident="fleet-robot") as hub:
            taken = (run, robot) in hub.alive(run)
    except (ValueError, ConnectionError) as e:
        print(f"fleet robot: {e}", file=sys.stderr)
        return EXIT_INVALID if isinstance(e, ValueError) else EXIT_FAILED
    if taken:
        print(f"fleet robot: {robot} already serves run {run} on this hub (its liveliness "
              "token is up); not starting a second one, the first keeps serving",
              file=sys.stderr)
        return EXIT_INVALID
    cfg = planned[robot].model_copy(update=dict(
        hub=connect, out_dir=str(robots_dir.resolve()), service=True, parent_pid=0,
        tls_ca=str(Path(tls_ca).resolve()) if tls_ca else ""))
    cfg_path = write_config(cfg, robots_dir)
    print(f"fleet robot: {robot} ({cfg.role}, session {cfg.session}, scenario j={cfg.scenario}"
          f") joins run {run} at {connect}; logs in {robots_dir}/; `fleet down --connect "
          f"{connect} --run {run}` or Ctrl-C stops it", file=sys.stderr, flush=True)
    # On a host of its own: the operator's thread settings stand (robot_env).
    os.execve(sys.executable, [sys.executable, "-m", "agents.run", str(cfg_path)],
              robot_env(creds.env(), keep_threads=True))  # its own credential, no secret
    return EXIT_FAILED  # not reached
