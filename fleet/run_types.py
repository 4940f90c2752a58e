"""What a fleet run is made of: its state, its groups of robots, its exit codes."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.config import RobotConfig
from fleet import launcher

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
    # Robots of the plan that were already serving on an external hub (fleet.attach).
    adopted: list[Any] = field(default_factory=list)


@dataclass
class Group:
    """Robots driven together by one bus identity of the supervisor."""

    driver_id: str
    robots: list[RobotConfig]
    plan: Any  # the mode's own plan of this group (conditions, session assignment, ...)
    procs: list[launcher.RobotProcess] = field(default_factory=list)
