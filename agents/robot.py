"""What every robot role shares: set-up, presence, the serve loop and orderly shutdown."""

from __future__ import annotations

import sys
import time

from agents.config import RobotConfig
from bus_sim.bus import Bus
from protocol import keys
from protocol import messages as m
from protocol.envelope import Envelope


class Robot:
    """A role sets itself up (`setup`), registers its endpoints, then serves until shutdown."""

    def __init__(self, cfg: RobotConfig, bus: Bus) -> None:
        self.cfg = cfg
        self.bus = bus
        self._stop = False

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

    def register(self) -> None:
        """Serve the control endpoint and the role's endpoints on the bus."""
        self.bus.serve(keys.CONTROL, self._control, self.control_kinds())
        self.endpoints()

    def run(self) -> None:
        t0 = time.perf_counter()
        self.setup()
        self.log(f"ready after {time.perf_counter() - t0:.1f} s")
        self.register()
        self.bus.declare_alive()
        while not self._stop:
            self.bus.spin_once(timeout=0.2)
        self.log("shutdown requested")
