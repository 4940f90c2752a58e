"""What a fleet run is made of: its state, its groups of robots, its mode, its exit codes."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from agents.config import RobotConfig
from fleet import launcher
from protocol import messages as m

if TYPE_CHECKING:
    from bus_sim.zenoh_bus import ZenohBus
    from fleet.run import FleetRun

SUPERVISOR = "supervisor"
EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_INTERRUPTED = 0, 1, 2, 130


class Interrupted(Exception):
    """SIGINT/SIGTERM reached the supervisor."""


class RunFailed(Exception):
    """The run cannot go on (a robot died or did not answer)."""


@dataclass
class RunState:
    """What a run has done so far; results.json is written from it."""

    run_id: str
    out_dir: Path
    robots: list[launcher.RobotProcess] = field(default_factory=list)
    stages: list[dict[str, object]] = field(default_factory=list)
    failures: list[dict[str, object]] = field(default_factory=list)
    status: str = "running"
    lock: threading.Lock = field(default_factory=threading.Lock)
    started: float = field(default_factory=time.monotonic)
    faults: list[dict[str, object]] = field(default_factory=list)
    # The CCL conditions the run drives (in fleet.mcap's `fleet` record, so a replay drives
    # the same ones: `--only` runs a subset of the scenario's).
    conditions: list[dict[str, Any]] = field(default_factory=list)
    traceback: str | None = None  # of a crash (a bug): kept in results.json
    # Robots of the plan that were already serving on an external hub (fleet.attach).
    adopted: list[Any] = field(default_factory=list)


@dataclass
class Group:
    """Robots driven together by one bus identity of the supervisor."""

    driver_id: str
    robots: list[RobotConfig]
    plan: Any  # the mode's own plan of this group (conditions, session assignment, ...)
    later: list[RobotConfig] = field(default_factory=list)  # planned, started by the mode later
    procs: list[launcher.RobotProcess] = field(default_factory=list)


Driver = Callable[["FleetRun", "ZenohBus", Group], None]


class Mode(Protocol):
    """What differs between CCL and DSI runs; everything else is the FleetRun's."""

    def groups(self, run: FleetRun) -> list[Group]:
        """The robots to start, grouped by the supervisor identity that drives them."""

    def wave(self, run: FleetRun) -> int:
        """How many groups run at the same time."""

    def total_stages(self, groups: list[Group]) -> int:
        """Length of the progress bar."""

    def drive(self, run: FleetRun, bus: ZenohBus, group: Group) -> None:
        """Talk to one ready group and leave it shut down."""

    def record(self, run: FleetRun, robot: str, reply: m.Body) -> None:
        """File one reply of a robot (the live driver and the replay driver share it)."""

    def check(self, run: FleetRun) -> None:
        """After teardown of a successful run: verify it (may fail it)."""

    def outputs(self, run: FleetRun) -> None:
        """After results.json of a successful run: tables, plots."""

    def table_rows(self, run: FleetRun, results: dict[str, Any]) -> list[dict[str, Any]]:
        """Rows of the terminal results table."""

    def sections(self, run: FleetRun) -> dict[str, Any]:
        """Mode-specific parts of results.json (fleet.mcap is merged by then)."""

    def report(self, run: FleetRun) -> None:
        """Mode-specific lines after the results table."""
