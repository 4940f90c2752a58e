"""`fleet up`: host the hub, spawn robots, drive the encounters, collect results, shut down."""

from __future__ import annotations

import os
import secrets
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Literal

from agents.config import RobotConfig
from bus_sim.bus import BusUnavailable
from bus_sim.world import World
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config
from fleet import launcher
from fleet.progress import Progress
from fleet.results import write_results
from fleet.scenario import Scenario
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError
from recordings.ledger import Ledger

SUPERVISOR = "supervisor"
EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_INTERRUPTED = 0, 1, 2, 130


class Interrupted(Exception):
    """SIGINT/SIGTERM reached the supervisor."""


class RunFailed(Exception):
    """The run cannot go on (a robot died or did not answer)."""


@dataclass
class RunState:
    run_id: str
    out_dir: Path
    robots: list[launcher.RobotProcess] = field(default_factory=list)
    stages: list[dict[str, object]] = field(default_factory=list)
    failures: list[dict[str, object]] = field(default_factory=list)
    status: str = "running"


def plan_sessions(sc: Scenario, world: World) -> dict[str, str]:
    """Model i of scenario j learns training session (6i + j) mod 25 (paper Sec. V-A (3))."""
    dates = world.training_dates
    return {("student0" if i == 0 else f"teacher{i}"): dates[(6 * i + sc.ccl.scenario) % len(dates)]
            for i in range(sc.ccl.teachers + 1)}


def plan_robots(sc: Scenario, run_id: str, hub: str, out_dir: Path) -> list[RobotConfig]:
    """One student (model 0) and the scenario's teachers (models 1..T)."""
    sessions = plan_sessions(sc, World(sc.world, seed=sc.seed))
    out = []
    for i, (robot, date) in enumerate(sessions.items()):
        role = "student" if i == 0 else "teacher"
        out.append(RobotConfig(
            run=run_id, robot=robot, role=role, index=i,
            hub=hub, out_dir=str(out_dir / "robots"), seed=sc.seed,
            session=date,
            world=sc.world.model_dump(mode="json"), learning=sc.learning,
            timeouts=sc.timeouts, parent_pid=os.getpid(), scenario=sc.ccl.scenario,
        ))
    return out


Driver = Callable[[ZenohBus, Scenario, "RunState", Progress], None]


def up(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
       quiet: bool = False, driver: Driver | None = None,
       rerun: Literal["off", "spawn", "save"] = "off", rerun_file: Path | None = None) -> int:
    """Run one scenario end to end; return the process exit code.

    `driver` talks to the ready fleet and must leave it shut down; the default drives the
    scenario's encounters (`fleet replay` passes one that re-sends a recording instead).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenario.toml").write_text(text)
    state = RunState(run_id or f"{sc.name}-{secrets.token_hex(4)}", out_dir)
    progress = Progress(quiet=quiet)
    if rerun != "off":
        from recordings.rerun_view import FleetView

        progress.view = FleetView(state.run_id, save=rerun_file if rerun == "save" else None,
                                  spawn=rerun == "spawn")
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    port = free_port()
    bus: ZenohBus | None = None
    code = EXIT_FAILED
    try:
        bus = ZenohBus(state.run_id, SUPERVISOR,
                       Ledger(SUPERVISOR, state.run_id, out_dir / "robots"),
                       config=hub_config(port))
        cfgs = plan_robots(sc, state.run_id, endpoint(port), out_dir)
        progress.start(state.run_id, [c.robot for c in cfgs], stages=sc.ccl.teachers + 1)
        state.robots = [launcher.spawn(c, out_dir / "robots") for c in cfgs]
        _wait_ready(bus, state, sc.timeouts.ready_s, progress)
        (driver or drive_encounters)(bus, sc, state, progress)
        state.status = "ok"
        code = EXIT_OK
    except Interrupted:
        state.status = "interrupted"
        code = EXIT_INTERRUPTED
    except RunFailed as e:
        state.status = "failed"
        state.failures.append({"robot": None, "error": str(e)})
        code = EXIT_FAILED
    finally:
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)  # finish the logs even on a second Ctrl-C
        launcher.stop_all(state.robots, sc.timeouts.shutdown_s)
        if bus is not None:
            bus.close()
        _note_crashes(state)
        if state.status == "ok" and state.failures:
            state.status, code = "failed", EXIT_FAILED
        results = write_results(sc, text, state)
        progress.finish(results, out_dir / "fleet.mcap")
        for s, h in old.items():
            signal.signal(s, h)
    return code


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)


def _wait_ready(bus: ZenohBus, state: RunState, timeout_s: float, progress: Progress) -> None:
    ready: set[str] = set()
    lock = threading.Lock()
    wanted = {p.id for p in state.robots}

    def on_change(robot: str, alive: bool) -> None:
        with lock:
            if alive and robot in wanted:
                ready.add(robot)

    bus.watch_alive(on_change)
    deadline = time.monotonic() + timeout_s
    shown: set[str] = set()
    while True:
        with lock:
            now_ready = set(ready)
        for r in sorted(now_ready - shown):
            progress.joined(r)
        shown = now_ready
        if now_ready == wanted:
            return
        dead = [p for p in state.robots if p.exit_code() is not None]
        if dead:
            raise RunFailed(f"robot {dead[0].id} exited with code {dead[0].exit_code()} "
                            "before it was ready")
        if time.monotonic() > deadline:
            raise RunFailed(f"robots not ready after {timeout_s:g} s: "
                            f"{', '.join(sorted(wanted - now_ready))}")
        time.sleep(0.05)


def ask(bus: ZenohBus, state: RunState, robot: str, body: m.Body, timeout: float) -> m.Body:
    try:
        _, reply = bus.request(robot, keys.CONTROL, body, timeout=timeout)
    except BusUnavailable as e:
        raise RunFailed(f"{robot} did not answer: {e.detail}") from None
    except ProtocolError as e:
        raise RunFailed(f"{robot} refused {type(body).__name__}: {e}") from None
    return reply


def ask_raw(bus: ZenohBus, key: str, payload: bytes, timeout: float) -> m.Body:
    """Re-send recorded request bytes; the reply, or RunFailed."""
    try:
        _, reply = bus.request_raw(key, payload, timeout=timeout)
    except BusUnavailable as e:
        raise RunFailed(f"{key} did not answer: {e.detail}") from None
    except ProtocolError as e:
        raise RunFailed(f"{key} refused a recorded request: {e}") from None
    return reply


def drive_encounters(bus: ZenohBus, sc: Scenario, state: RunState, progress: Progress) -> None:
    """Stage 0, then one encounter per teacher in order, then shut every robot down."""
    student = state.robots[0].id
    teachers = [p.id for p in state.robots[1:]]
    for stage in range(len(teachers) + 1):
        bus.stage = stage
        if stage == 0:
            body: m.Body = m.Evaluate(stage=0, strategy=sc.ccl.strategy)
        else:
            body = m.Encounter(teacher=teachers[stage - 1], stage=stage,
                               strategy=sc.ccl.strategy, n=sc.ccl.n, p_enc=sc.ccl.p_enc,
                               x_dense=sc.ccl.x_dense, p_k=sc.ccl.p_k)
        progress.stage_started(stage, teachers[stage - 1] if stage else None)
        report = ask(bus, state, student, body, sc.timeouts.stage_s)
        if not isinstance(report, m.StageReport):
            raise RunFailed(f"{student} answered {type(report).__name__} to a stage request")
        record_stage(state, progress, report)
    bus.stage = len(state.stages)
    for p in state.robots:
        ask(bus, state, p.id, m.Shutdown(reason="run complete"), timeout=10.0)
    wait_exit(state, sc.timeouts.shutdown_s)


def record_stage(state: RunState, progress: Progress, report: m.StageReport) -> None:
    row = {"stage": report.stage, "teacher": report.teacher,
           "accuracy": report.accuracy, "macro_accuracy": report.macro_accuracy,
           "pseudo_samples": report.pseudo_samples,
           "known_classes": list(report.known_classes)}
    state.stages.append(row)
    progress.stage_done(row)


def wait_exit(state: RunState, grace_s: float) -> None:
    """After the shutdown messages: every robot must exit on its own."""
    if not launcher.wait_all(state.robots, grace_s + 10.0):
        raise RunFailed("robots did not exit after shutdown")


def _note_crashes(state: RunState) -> None:
    for p in state.robots:
        code = p.exit_code()
        if code not in (0, None) and not p.stopped:
            state.failures.append({"robot": p.id, "exit_code": code,
                                   "stderr_tail": p.log_tail()})
