"""One fleet lifecycle for every mode: signals, hub, robots, drivers, teardown, results.

A `Mode` (CCL, DSI) says which robots to start, in which groups, and how to drive a group; the
`FleetRun` does everything else the same way for all of them: it hosts the hub, spawns the
groups (up to the mode's `wave` at a time, as a pool), waits for their liveliness tokens,
drives every group on its own thread through its own bus identity (so each identity sends
in a deterministic order), stops every robot, merges the logs and writes results.json — also
when the run fails or is interrupted.
"""

from __future__ import annotations

import os
import secrets
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from agents.config import RobotConfig
from bus_sim.bus import BusUnavailable
from bus_sim.zenoh_bus import ZenohBus
from fleet import launcher
from fleet.hub import Hub, open_hub
from fleet.progress import Progress
from fleet.results import write_results
from fleet.run_signals import Ready, Signals
from fleet.run_types import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    SUPERVISOR,
    Group,
    Interrupted,
    RunFailed,
    RunState,
)
from fleet.scenario import Scenario
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError

Driver = Callable[["FleetRun", ZenohBus, Group], None]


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


class FleetRun:
    """One run of a scenario in one mode, from the hub's start to results.json."""

    def __init__(self, sc: Scenario, text: str, out_dir: Path, mode: Mode, *,
                 run_id: str | None = None, quiet: bool = False, driver: Driver | None = None,
                 progress: Progress | None = None, command: str = "fleet up") -> None:
        self.sc, self.text, self.mode, self.command = sc, text, mode, command
        self.state = RunState(run_id or f"{sc.name}-{secrets.token_hex(4)}", out_dir)
        self.progress = progress or Progress(quiet=quiet)
        self.driver = driver
        self.hub: Hub | None = None
        self.ready = Ready()
        self.groups: list[Group] = []
        self._buses: list[ZenohBus] = []

    @property
    def run_id(self) -> str:
        return self.state.run_id

    @property
    def out_dir(self) -> Path:
        return self.state.out_dir

    @property
    def robots_dir(self) -> Path:
        return self.state.out_dir / "robots"

    def robot_config(self, robot: str, role: str, index: int, session: str, *,
                     scenario: int = 0, params: dict[str, Any] | None = None) -> RobotConfig:
        """A robot's config for this run (hub, seed, world and learning of the scenario);
        before the hub is up (a replay needs no hub) its endpoint is empty."""
        sc = self.sc
        hub = self.hub.endpoint if self.hub is not None else ""
        return RobotConfig(run=self.run_id, robot=robot, role=role, index=index,
                           hub=hub, out_dir=str(self.robots_dir), seed=sc.seed,
                           session=session, world=sc.world.model_dump(mode="json"),
                           learning=sc.learning, timeouts=sc.timeouts,
                           parent_pid=os.getpid(), scenario=scenario, params=params or {})

    # --- the lifecycle --------------------------------------------------------------------
    def execute(self) -> int:
        """Run every group of the mode to the end; return the exit code."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "scenario.toml").write_text(self.text)
        signals = Signals()
        st = self.state
        code = EXIT_FAILED
        try:
            self.hub = open_hub(self.run_id, SUPERVISOR, self.robots_dir)
            self.groups = self.mode.groups(self)
            self.progress.plan(self.sc, [r for g in self.groups for r in g.robots])
            self.progress.start(self.run_id, [r.robot for g in self.groups for r in g.robots],
                                stages=self.mode.total_stages(self.groups))
            self.hub.bus.watch_alive(self.ready.on_change)
            self._run_groups(self.groups, self.mode.wave(self))
            st.status, code = "ok", EXIT_OK
        except Interrupted:
            st.status, code = "interrupted", EXIT_INTERRUPTED
        except RunFailed as e:
            st.status, code = "failed", EXIT_FAILED
            st.failures.append({"robot": None, "error": str(e)})
        finally:
            signals.ignore()
            self._teardown()
            if st.status == "ok" and st.failures:
                st.status, code = "failed", EXIT_FAILED
            if st.status == "ok":
                code = self._guarded(signals, self.mode.check, code)
            results = write_results(self.sc, self.text, st, lambda: self.mode.sections(self))
            if st.status == "ok":
                code = self._guarded(signals, self.mode.outputs, code)
            self.progress.finish({**results, "stages": self.mode.table_rows(self, results)},
                                 self.out_dir / "fleet.mcap")
            self.mode.report(self)
            signals.restore()
        return code

    def _guarded(self, signals: Signals, step: Callable[[FleetRun], None], code: int) -> int:
        """Run a post-run step interruptibly; a failure or Ctrl-C there fails the run."""
        signals.arm()
        try:
            step(self)
        except Interrupted:
            self.state.status, code = "interrupted", EXIT_INTERRUPTED
        except RunFailed as e:
            self.state.status, code = "failed", EXIT_FAILED
            self.state.failures.append({"robot": None, "error": str(e)})
        finally:
            signals.ignore()
        return code

    def _run_groups(self, groups: list[Group], width: int) -> None:
        """Up to `width` groups at a time, as a pool: when a group is done the next one is
        spawned at once, so no group waits for the slowest of a wave and the cores stay busy.
        Each group: spawn its robots, wait until they are ready, drive it."""
        assert self.hub is not None
        drive = self.driver or self.mode.drive
        todo, errors, lock = list(groups), [], threading.Lock()

        def worker() -> None:
            while True:
                with lock:  # spawned under the lock: once `todo` is cleared, nothing more is
                    if errors or not todo:
                        return
                    g = todo.pop(0)
                    g.procs = [self.spawn(c) for c in g.robots]
                try:
                    self.wait_ready(g.procs)
                    bus = self.hub.bus
                    if g.driver_id != SUPERVISOR:
                        bus = self.hub.client(self.run_id, g.driver_id, self.robots_dir)
                        self._buses.append(bus)
                    drive(self, bus, g)
                except BaseException as e:  # noqa: BLE001 - handed to the main thread
                    with lock:
                        errors.append(e)

        try:
            if width <= 1 or len(groups) <= 1:
                worker()
            else:
                threads = [threading.Thread(target=worker, daemon=True)
                           for _ in range(min(width, len(groups)))]
                for t in threads:
                    t.start()
                for t in threads:
                    while t.is_alive():
                        t.join(0.2)  # short joins keep the main thread responsive to Ctrl-C
        finally:
            with lock:
                todo.clear()  # interrupted: no group is spawned after the teardown's stop_all
        if errors:
            raise errors[0]

    def _teardown(self) -> None:
        launcher.stop_all(self.state.robots, self.sc.timeouts.shutdown_s)
        for b in self._buses:
            b.close()
        if self.hub is not None:
            self.hub.bus.close()
        for p in self.state.robots:
            code = p.exit_code()
            if code not in (0, None) and not p.stopped:
                self.state.failures.append({"robot": p.id, "exit_code": code,
                                            "stderr_tail": p.log_tail()})

    # --- services for modes ----------------------------------------------------------------
    def spawn(self, cfg: RobotConfig) -> launcher.RobotProcess:
        """Start one robot process of this run (it joins the hub with the run's credential)."""
        assert self.hub is not None
        proc = launcher.spawn(cfg, self.robots_dir, self.hub.robot_env())
        self.state.robots.append(proc)
        return proc

    def wait_ready(self, procs: list[launcher.RobotProcess]) -> None:
        """Until every robot's liveliness token is up; RunFailed if one dies or time runs out."""
        timeout_s = self.sc.timeouts.ready_s
        wanted = {p.id for p in procs}
        deadline = time.monotonic() + timeout_s
        shown: set[str] = set()
        while True:
            now_ready = self.ready.snapshot() & wanted
            for r in sorted(now_ready - shown):
                self.progress.joined(r)
            shown = now_ready
            if now_ready == wanted:
                return
            dead = [p for p in procs if p.exit_code() is not None]
            if dead:
                raise RunFailed(f"robot {dead[0].id} exited with code {dead[0].exit_code()} "
                                "before it was ready")
            if time.monotonic() > deadline:
                raise RunFailed(f"robots not ready after {timeout_s:g} s: "
                                f"{', '.join(sorted(wanted - now_ready))}")
            time.sleep(0.05)

    def wait_gone(self, robot: str, timeout_s: float = 10.0) -> None:
        """Until `robot`'s liveliness token is gone (a restarted robot must not count early)."""
        deadline = time.monotonic() + timeout_s
        while robot in self.ready.snapshot() and time.monotonic() < deadline:
            time.sleep(0.02)

    @staticmethod
    def request(bus: ZenohBus, robot: str, endpoint: str, body: m.Body,
                timeout: float) -> m.Body:
        """Ask one robot; its validated reply, or RunFailed naming the robot."""
        try:
            _, reply = bus.request(robot, endpoint, body, timeout=timeout)
        except BusUnavailable as e:
            raise RunFailed(f"{robot} did not answer: {e.detail}") from None
        except ProtocolError as e:
            raise RunFailed(f"{robot}/{endpoint} refused {type(body).__name__}: {e}") from None
        return reply

    @staticmethod
    def request_raw(bus: ZenohBus, key: str, payload: bytes, timeout: float) -> m.Body:
        """Re-send recorded request bytes; the reply, or RunFailed."""
        try:
            _, reply = bus.request_raw(key, payload, timeout=timeout)
        except BusUnavailable as e:
            raise RunFailed(f"{key} did not answer: {e.detail}") from None
        except ProtocolError as e:
            raise RunFailed(f"{key} refused a recorded request: {e}") from None
        return reply

    def shutdown(self, bus: ZenohBus, group: Group) -> None:
        """Ask every live robot of the group to shut down, then wait until all have exited."""
        for r, p in zip(group.robots, group.procs, strict=True):
            if p.exit_code() is None:
                self.request(bus, r.robot, keys.CONTROL, m.Shutdown(reason="run complete"),
                             timeout=10.0)
        self.wait_exit(group.procs)

    def wait_exit(self, procs: list[launcher.RobotProcess]) -> None:
        """After the shutdown messages: every robot must exit on its own."""
        if not launcher.wait_all(procs, self.sc.timeouts.shutdown_s + 10.0):
            raise RunFailed("robots did not exit after shutdown")
