"""What every robot role shares: set-up, presence, the serve loop and orderly shutdown."""

from __future__ import annotations

import os
import socket
import sys
import time
from pathlib import Path

from agents.config import RobotConfig
from bus_sim.bus import Bus
from protocol import keys
from protocol import messages as m
from protocol.envelope import Envelope
from protocol.status import STATUS_QUERY, StatusReply, StrategyInfo


class IdInUse(Exception):
    """Another robot with this id already serves this run: this one must not start."""


class Robot:
    """A role sets itself up (`setup`), registers its endpoints, then serves until shutdown."""

    def __init__(self, cfg: RobotConfig, bus: Bus) -> None:
        self.cfg = cfg
        self.bus = bus
        self._stop = False
        if cfg.members:
            bus.members = frozenset(cfg.members)

    def setup(self) -> None:
        """Build the robot's own view of the world and train; override."""

    def endpoints(self) -> None:
        """Register role endpoints with self.bus.serve; override."""

    def control(self, env: Envelope, body: m.Body) -> m.Body:
        """Handle control messages other than shutdown; override."""
        raise ValueError(f"{self.cfg.role} does not handle {type(body).__name__}")

    def _control(self, env: Envelope, body: m.Body) -> m.Body:
        if isinstance(body, m.Shutdown):
            self._stop = True
            return m.Ack()
        return self.control(env, body)

    def control_kinds(self) -> set[str]:
        return {m.SHUTDOWN}

    def log(self, text: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {self.cfg.robot}: {text}", file=sys.stderr,
              flush=True)

    def status(self, env: Envelope, body: m.Body) -> StatusReply:
        """Who this robot is (protocol.status); answered on the transport's thread."""
        c = self.cfg
        return StatusReply(robot=c.robot, run=c.run, role=c.role, index=c.index,
                           session=c.session, scenario=c.scenario, seed=c.seed,
                           plan=self._plan, service=c.service, host=socket.gethostname(),
                           pid=os.getpid(), log_dir=str(Path(c.out_dir).resolve()),
                           endpoints=self.bus.served_endpoints(),
                           strategies=self.strategies())

    def strategies(self) -> list[StrategyInfo]:
        """The query strategies this robot answers (its status reply says); a role that
        teaches overrides it (agents.teacher_endpoints.advertised)."""
        return []

    def check_id_free(self, *, starting_too: bool = False) -> None:
        """IdInUse if a robot with our id already serves the run (its token is up) or, with
        `starting_too`, is still preparing to (its `starting` token is up)."""
        for endpoint in (keys.ALIVE, keys.STARTING) if starting_too else (keys.ALIVE,):
            if self.bus.peer_alive(self.cfg.robot, endpoint):
                what = "serves" if endpoint == keys.ALIVE else "is preparing to serve"
                raise IdInUse(f"{self.cfg.robot} already {what} run {self.cfg.run} (its "
                              f"liveliness token {keys.key(self.cfg.run, self.cfg.robot, endpoint)}"
                              " is up); this one does not start, the first keeps on")

    def register(self) -> None:
        """Serve the control endpoint and the role's endpoints on the bus."""
        self._plan = self.cfg.plan_digest()
        self.bus.serve(keys.CONTROL, self._control, self.control_kinds())
        self.endpoints()
        self.bus.serve(keys.STATUS, self.status, {STATUS_QUERY})

    def run(self) -> None:
        t0 = time.perf_counter()
        self.check_id_free(starting_too=True)  # before the training: a duplicate fails fast
        self.bus.declare_starting()  # visible while it trains (fleet status, fleet up --connect)
        self.setup()
        self.log(f"ready after {time.perf_counter() - t0:.1f} s")
        # Again just before serving: no second queryable may ever answer on a live id's keys
        # (a start at the very same moment as another's stays possible: zenoh has no claim).
        self.check_id_free()
        self.register()
        self.bus.declare_alive()
        while not self._stop:
            self.bus.spin_once(timeout=0.2)
        self.log("shutdown requested")
