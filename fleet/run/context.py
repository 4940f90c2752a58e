"""What a mode may ask of a run (`PlanContext`, `RunContext`), the run's state, its exit codes.

A leaf of `fleet/run/`: the modes (fleet/modes/) are written against these protocols, never
against the lifecycle (`fleet.run.lifecycle.FleetRun`) that implements them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from agents.config import RobotConfig
from bus_sim.zenoh_bus import ZenohBus
from fleet.deploy.hub import Hub
from fleet.deploy.launcher import RobotProcess, robot_config
from fleet.run.presence import Ready
from fleet.scenario import Scenario
from fleet.view.terminal import Progress
from protocol import keys
from protocol import messages as m

SUPERVISOR = keys.SUPERVISOR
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
    robots: list[RobotProcess] = field(default_factory=list)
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
    # Robots of the plan that were already serving on an external hub (fleet.run.attach).
    adopted: list[Any] = field(default_factory=list)


@dataclass
class Group:
    """Robots driven together by one bus identity of the supervisor."""

    driver_id: str
    robots: list[RobotConfig]
    plan: Any  # the mode's own plan of this group (conditions, session assignment, ...)
    later: list[RobotConfig] = field(default_factory=list)  # planned, started by the mode later
    procs: list[RobotProcess] = field(default_factory=list)


class PlanContext(Protocol):
    """What planning a run's robots needs: the scenario, the run's names and folders."""

    @property
    def sc(self) -> Scenario: ...

    @property
    def run_id(self) -> str: ...

    @property
    def out_dir(self) -> Path: ...

    @property
    def robots_dir(self) -> Path: ...

    def robot_config(self, robot: str, role: str, index: int, session: str, *,
                     scenario: int = 0, params: dict[str, Any] | None = None) -> RobotConfig:
        """A robot's config for this run (fleet.deploy.launcher.robot_config)."""


@dataclass(frozen=True)
class Planning:
    """A `PlanContext` with no hub: the robots `fleet up` would start, for replays and views."""

    sc: Scenario
    run_id: str
    out_dir: Path

    @property
    def robots_dir(self) -> Path:
        return self.out_dir / "robots"

    def robot_config(self, robot: str, role: str, index: int, session: str, *,
                     scenario: int = 0, params: dict[str, Any] | None = None) -> RobotConfig:
        return robot_config(self.sc, self.run_id, self.robots_dir, "", robot, role, index,
                            session, scenario=scenario, params=params)


class RunContext(PlanContext, Protocol):
    """What a mode's drivers may do with a live run (implemented by FleetRun)."""

    @property
    def state(self) -> RunState: ...

    @property
    def progress(self) -> Progress: ...

    @property
    def hub(self) -> Hub | None: ...

    @property
    def ready(self) -> Ready: ...

    @property
    def command(self) -> str: ...

    @property
    def replaying(self) -> bool:
        """True when a replay's driver re-sends recorded requests instead of the mode's."""

    def spawn(self, cfg: RobotConfig) -> RobotProcess:
        """Start one robot process of this run."""

    def wait_ready(self, procs: list[RobotProcess]) -> None:
        """Until every robot's liveliness token is up; RunFailed otherwise."""

    def wait_gone(self, robot: str, timeout_s: float = 10.0) -> None:
        """Until `robot`'s liveliness token is gone."""

    def wait_exit(self, procs: list[RobotProcess]) -> None:
        """After the shutdown messages: every robot must exit on its own."""

    def shutdown(self, bus: ZenohBus, group: Group) -> None:
        """Ask every live robot of the group to shut down; wait until all have exited."""

    def request(self, bus: ZenohBus, robot: str, endpoint: str, body: m.Body,
                timeout: float) -> m.Body:
        """Ask one robot; its validated reply, or RunFailed saying what happened to it."""

    def request_raw(self, bus: ZenohBus, key: str, payload: bytes, timeout: float) -> m.Body:
        """Re-send recorded request bytes; the reply, or RunFailed."""


Driver = Callable[[RunContext, ZenohBus, Group], None]


class Mode(Protocol):
    """What differs between CCL, DSI and living-fleet runs; everything else is the run's."""

    def groups(self, plan: PlanContext) -> list[Group]:
        """The robots to start, grouped by the supervisor identity that drives them."""

    def prepare(self, run: RunContext) -> None:
        """Once the hub is up and the groups planned, before any robot starts."""

    def wave(self, run: RunContext) -> int:
        """How many groups run at the same time."""

    def total_stages(self, groups: list[Group]) -> int:
        """Length of the progress bar."""

    def drive(self, run: RunContext, bus: ZenohBus, group: Group) -> None:
        """Talk to one ready group and leave it shut down."""

    def record(self, run: RunContext, robot: str, reply: m.Body) -> None:
        """File one reply of a robot (the live driver and the replay driver share it)."""

    def check(self, run: RunContext) -> None:
        """After teardown of a successful run: verify it (may fail it)."""

    def outputs(self, run: RunContext) -> None:
        """After results.json of a successful run: tables, plots."""

    def table_rows(self, run: RunContext, results: dict[str, Any]) -> list[dict[str, Any]]:
        """Rows of the terminal results table."""

    def sections(self, run: RunContext) -> dict[str, Any]:
        """Mode-specific parts of results.json (fleet.mcap is merged by then)."""

    def report(self, run: RunContext) -> None:
        """Mode-specific lines after the results table."""
