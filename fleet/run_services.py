"""Requests from the supervisor to its robots, with the reason when a robot is silent."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from bus_sim.bus import BusUnavailable
from fleet import launcher
from fleet.run_support import Ready, why_silent
from fleet.run_types import RunFailed, RunState
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError

if TYPE_CHECKING:
    from bus_sim.zenoh_bus import ZenohBus
    from fleet.scenario import Scenario


class RequestServices:
    """Mixed into FleetRun: `request` and friends, for the modes' drivers."""

    state: RunState
    ready: Ready
    sc: Scenario

    def request(self, bus: ZenohBus, robot: str, endpoint: str, body: m.Body,
                timeout: float) -> m.Body:
        """Ask one robot; its validated reply, or RunFailed saying what happened to it."""
        t0 = time.monotonic()
        try:
            _, reply = bus.request(robot, endpoint, body, timeout=timeout)
        except BusUnavailable as e:
            raise RunFailed(self._silent(robot, t0, timeout, e.detail)) from None
        except ProtocolError as e:
            raise RunFailed(f"{robot}/{endpoint} refused {type(body).__name__}: {e}") from None
        return reply

    def request_raw(self, bus: ZenohBus, key: str, payload: bytes, timeout: float) -> m.Body:
        """Re-send recorded request bytes; the reply, or RunFailed."""
        t0 = time.monotonic()
        try:
            _, reply = bus.request_raw(key, payload, timeout=timeout)
        except BusUnavailable as e:
            raise RunFailed(self._silent(keys.parse(key)[1], t0, timeout, e.detail)) from None
        except ProtocolError as e:
            raise RunFailed(f"{key} refused a recorded request: {e}") from None
        return reply

    def _silent(self, robot: str, started: float, timeout: float, detail: str) -> str:
        procs = [p for p in self.state.robots if p.id == robot]
        return why_silent(robot, procs[-1] if procs else None, self.ready, started, timeout,
                          detail)

    def wait_exit(self, procs: list[launcher.RobotProcess]) -> None:
        """After the shutdown messages: every robot must exit on its own."""
        if not launcher.wait_all(procs, self.sc.timeouts.shutdown_s + 10.0):
            raise RunFailed("robots did not exit after shutdown")
