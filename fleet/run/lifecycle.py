"""One fleet lifecycle for every mode: signals, hub, robots, drivers, teardown, results.

A `Mode` (CCL, DSI, the living fleet: fleet/run/context.py) says which robots to start, in
which groups, and how to drive a group; the `FleetRun` does everything else the same way for
all of them: it hosts the hub, spawns the groups (up to the mode's `wave` at a time, as a
pool), waits for their liveliness tokens, drives every group on its own thread through its
own bus identity (so each identity sends in a deterministic order), stops every robot, merges
the logs and writes results.json — also when the run fails or is interrupted.
"""

from __future__ import annotations

import secrets
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from agents.config import RobotConfig
from bus_sim.bus import BusUnavailable
from bus_sim.zenoh_bus import ZenohBus
from fleet.deploy import launcher
from fleet.deploy.hub import Hub, open_hub
from fleet.run import folder as run_folder
from fleet.run.context import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_INVALID,
    EXIT_OK,
    SUPERVISOR,
    Driver,
    Group,
    Interrupted,
    Mode,
    RunFailed,
    RunState,
)
from fleet.run.members import assign_members, members
from fleet.run.presence import Ready, why_silent
from fleet.run.results import ResultsNotWritten, write_results
from fleet.run.watchdog import Watchdog
from fleet.scenario import Scenario
from fleet.view.terminal import Progress
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError


class FleetRun:
    """One run of a scenario in one mode, from the hub's start to results.json."""

    def __init__(self, sc: Scenario, text: str, out_dir: Path, mode: Mode, *,
                 run_id: str | None = None, quiet: bool = False, driver: Driver | None = None,
                 progress: Progress | None = None, command: str = "fleet up",
                 force: bool = False, attach: Any = None) -> None:
        self.sc, self.text, self.mode, self.command, self.force = sc, text, mode, command, force
        self.attach = attach  # fleet.run.attach.Attach: an external hub, robots already on it
        self.state = RunState(run_id or f"{sc.name}-{secrets.token_hex(4)}", out_dir)
        self.progress = progress or Progress(quiet=quiet)
        self.driver = driver
        self.hub: Hub | None = None
        self.ready = Ready()
        self.groups: list[Group] = []
        self._buses: list[ZenohBus] = []
        self._members: frozenset[str] = frozenset()
        self.watchdog: Watchdog | None = None
        self.on_start: Callable[[], None] | None = None  # once the folder is claimed

    @property
    def run_id(self) -> str:
        return self.state.run_id

    @property
    def out_dir(self) -> Path:
        return self.state.out_dir

    @property
    def robots_dir(self) -> Path:
        return self.state.out_dir / "robots"

    @property
    def replaying(self) -> bool:
        return self.driver is not None

    def robot_config(self, robot: str, role: str, index: int, session: str, *,
                     scenario: int = 0, params: dict[str, Any] | None = None) -> RobotConfig:
        """A robot's config for this run; before the hub is up its endpoint is empty."""
        return launcher.robot_config(self.sc, self.run_id, self.robots_dir,
                                     self.hub.endpoint if self.hub is not None else "",
                                     robot, role, index, session, scenario=scenario,
                                     params=params)

    # --- the lifecycle --------------------------------------------------------------------
    def execute(self) -> int:
        """Run every group of the mode to the end; return the exit code. The folder is claimed
        first (fleet/run/folder.py): one that cannot be used is exit 2 and nothing starts."""
        try:
            folder = run_folder.claim(self.out_dir, force=self.force)
        except run_folder.FolderError as e:
            print(f"fleet: {e}", file=sys.stderr)
            return EXIT_INVALID
        if folder.moved_to is not None:
            print(f"fleet: --force: moved the previous contents of {self.out_dir} to "
                  f"{folder.moved_to}", file=sys.stderr)
        try:
            return self._execute()
        finally:
            folder.release()

    def _execute(self) -> int:
        signals = Signals()
        st = self.state
        code = EXIT_FAILED
        try:
            (self.out_dir / "scenario.toml").write_text(self.text)
            if self.on_start is not None:
                self.on_start()
            self.watchdog = Watchdog(self.sc.timeouts.shutdown_s, self.out_dir / "watchdog.log")
            self.hub = (open_hub(self.run_id, SUPERVISOR, self.robots_dir)
                        if self.attach is None else self.attach.hub(self))
            self.groups = self.mode.groups(self)
            assign_members(self.groups)
            # The supervisor's own identities hear only the run's members too (bus_sim.bus).
            self._members = frozenset(members(self.groups))
            self.hub.bus.members = self._members
            if self.attach is not None:  # every robot already on the hub, before one starts
                self.attach.check_all(self, [c for g in self.groups for c in g.robots])
            self.mode.prepare(self)
            self.progress.plan(self.sc, [r for g in self.groups for r in g.robots])
            self.progress.start(self.run_id, [r.robot for g in self.groups for r in g.robots],
                                stages=self.mode.total_stages(self.groups))
            self.hub.bus.watch_alive(self.ready.on_change)
            self._run_groups(self.groups, self.mode.wave(self))
            st.status, code = "ok", EXIT_OK
        except Interrupted:
            st.status, code = "interrupted", EXIT_INTERRUPTED
        except Exception as e:  # noqa: BLE001 - RunFailed; or a bug, a full disk: say so
            code = self._failed(e)
        finally:
            signals.ignore()
            self._teardown()
            if st.status == "ok" and st.failures:
                st.status, code = "failed", EXIT_FAILED
            if st.status == "ok":
                code = self._guarded(signals, self.mode.check, code)
            results = self._results()
            code = EXIT_FAILED if code == EXIT_OK and st.status != "ok" else code
            if st.status == "ok":
                code = self._guarded(signals, self.mode.outputs, code)
            say_outcome(self, results, code)
            signals.restore()
        return code

    def _failed(self, e: Exception) -> int:
        """File why the run ended: RunFailed is "failed"; anything else "crashed", with its
        traceback in results.json (never "running" there)."""
        st = self.state
        st.status = "failed" if isinstance(e, RunFailed) else "crashed"
        if st.status == "crashed":
            st.traceback = traceback.format_exc()[-8000:]  # results.json keeps it, the terminal not
            st.failures.append({"robot": None, "error": f"{type(e).__name__}: {e}"[:2000]
                                + " (traceback in results.json)"})
        else:
            st.failures.append({"robot": None, "error": str(e)[:2000]})
        return EXIT_FAILED

    def _results(self) -> dict[str, Any]:
        """Merge the logs and write results.json; if it cannot be written, a failure says so."""
        try:
            return write_results(self.sc, self.text, self.state, lambda: self.mode.sections(self))
        except ResultsNotWritten as e:
            self.state.status = "failed" if self.state.status == "ok" else self.state.status
            self.state.failures.append({"robot": None, "error": str(e)})
            return e.results

    def _guarded(self, signals: Signals, step: Callable[[FleetRun], None], code: int) -> int:
        """Run a post-run step interruptibly; a failure or Ctrl-C there fails the run."""
        signals.arm()
        try:
            step(self)
        except Interrupted:
            self.state.status, code = "interrupted", EXIT_INTERRUPTED
        except Exception as e:  # noqa: BLE001 - as in the run itself
            code = self._failed(e)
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
                    g.procs = [self.spawn(c) if self.attach is None else self.attach.start(self, c)
                               for c in g.robots]
                try:
                    self.wait_ready(g.procs)
                    bus = self.hub.bus
                    if g.driver_id != SUPERVISOR:
                        bus = self.hub.client(self.run_id, g.driver_id, self.robots_dir)
                        bus.members = self._members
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
        """Stop every robot, close the supervisor's buses (finishing its logs), dismiss the
        watchdog; what fails here is a failure of the run, never a traceback."""
        launcher.stop_all(self.state.robots, self.sc.timeouts.shutdown_s)
        closing = [*self._buses, *([self.hub.bus] if self.hub is not None else [])]
        for b in closing:
            try:
                b.close()
            except Exception as e:  # noqa: BLE001 - a full disk while finishing its log
                self.state.failures.append({"robot": b.robot, "error": f"its log could not "
                                            f"be finished: {type(e).__name__}: {e}"})
        if self.watchdog is not None:
            self.watchdog.close()
        for p in self.state.robots:
            code = p.exit_code()
            if code not in (0, None) and not p.stopped:
                self.state.failures.append({"robot": p.id, "exit_code": code,
                                            "stderr_tail": p.log_tail()})

    # --- services for modes (fleet.run.context.RunContext) ---------------------------------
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
        if self.hub is not None and not self.hub.alive():
            return (f"{robot} is out of reach: the hub at {self.hub.endpoint} is gone (this "
                    "supervisor is connected to no hub), and every robot on it with it")
        procs = [p for p in self.state.robots if p.id == robot]
        return why_silent(robot, procs[-1] if procs else None, self.ready, started, timeout,
                          detail)

    def wait_exit(self, procs: list[launcher.RobotProcess]) -> None:
        """After the shutdown messages: every robot must exit on its own."""
        if not launcher.wait_all(procs, self.sc.timeouts.shutdown_s + 10.0):
            raise RunFailed("robots did not exit after shutdown")

    def spawn(self, cfg: RobotConfig) -> launcher.RobotProcess:
        """Start one robot process of this run (it joins the hub with the run's credential)."""
        assert self.hub is not None
        proc = launcher.spawn(cfg, self.robots_dir, self.hub.robot_env(cfg.robot))
        self.state.robots.append(proc)
        if self.watchdog is not None:
            self.watchdog.watch(proc.pid)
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
                last = dead[0].log_tail(1).strip()
                raise RunFailed(f"robot {dead[0].id} exited with code {dead[0].exit_code()} "
                                "before it was ready" + (f" ({last})" if last else ""))
            if time.monotonic() > deadline:
                raise RunFailed(f"robots not ready after {timeout_s:g} s: "
                                f"{', '.join(sorted(wanted - now_ready))}")
            time.sleep(0.05)

    def wait_gone(self, robot: str, timeout_s: float = 10.0) -> None:
        """Until `robot`'s liveliness token is gone (a restarted robot must not count early)."""
        deadline = time.monotonic() + timeout_s
        while robot in self.ready.snapshot() and time.monotonic() < deadline:
            time.sleep(0.02)

    def shutdown(self, bus: ZenohBus, group: Group) -> None:
        """Ask every live robot of the group to shut down, then wait until all have exited."""
        for r, p in zip(group.robots, group.procs, strict=True):
            if p.exit_code() is None:
                self.request(bus, r.robot, keys.CONTROL, m.Shutdown(reason="run complete"),
                             timeout=10.0)
        self.wait_exit(group.procs)


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)


class Signals:
    """SIGINT/SIGTERM raise Interrupted while armed; ignored while the logs are finished."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.old = {s: signal.signal(s, _raise_interrupted) for s in self.SIGNALS}

    def arm(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, _raise_interrupted)

    def ignore(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_IGN)  # finish the logs even on a second Ctrl-C

    def restore(self) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)


def say_outcome(run: FleetRun, results: dict[str, Any] | None, code: int) -> None:
    """The terminal summary; failures and the folder are said even with --quiet."""
    if results is not None:
        try:
            run.progress.finish({**results, "stages": run.mode.table_rows(run, results)},
                                 run.out_dir / "fleet.mcap")
            run.mode.report(run)
        except Exception as e:  # noqa: BLE001 - the display must not hide the outcome
            print(f"fleet: could not show the results: {type(e).__name__}: {e}",
                  file=sys.stderr)
    if run.progress.console.quiet and code != EXIT_OK:
        for f in run.state.failures:
            what = f.get("error") or f"exited with code {f.get('exit_code')}"
            who = f"{f['robot']}: " if f.get("robot") else ""
            print(f"fleet: {run.state.status}: {who}{what}"[:2000], file=sys.stderr)
        if run.state.status == "interrupted":
            print("fleet: interrupted", file=sys.stderr)
    print(f"run folder: {run.out_dir}", file=sys.stderr)
