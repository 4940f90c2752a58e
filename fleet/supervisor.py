"""`fleet up`: host the hub, spawn robots, drive the encounters, collect results, shut down."""

from __future__ import annotations

import json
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

import msgspec

from agents.config import RobotConfig
from bus_sim.bus import BusUnavailable
from bus_sim.world import World
from bus_sim.zenoh_bus import ZenohBus
from fleet import launcher
from fleet.hub import open_hub
from fleet.progress import Progress
from fleet.results import write_results
from fleet.scenario import Condition, Fault, Scenario, conditions
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError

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
    lock: threading.Lock = field(default_factory=threading.Lock)
    started: float = field(default_factory=time.monotonic)
    faults: list[dict[str, object]] = field(default_factory=list)


@dataclass
class FleetPlan:
    """The robots of one scenario j and the conditions they serve, in order."""

    scenario: int
    driver_id: str  # the supervisor's bus identity towards these robots
    robots: list[RobotConfig]
    conditions: list[Condition]
    procs: list[launcher.RobotProcess] = field(default_factory=list)

    @property
    def student(self) -> str:
        return self.robots[0].robot

    @property
    def teachers(self) -> list[str]:
        return [r.robot for r in self.robots[1:]]


def robot_ids(teachers: int, prefix: str = "") -> list[str]:
    return [f"{prefix}student0"] + [f"{prefix}teacher{i}" for i in range(1, teachers + 1)]


def plan_sessions(sc: Scenario, world: World, scenario: int | None = None,
                  prefix: str = "") -> dict[str, str]:
    """Model i of scenario j learns training session (6i + j) mod 25 (paper Sec. V-A (3))."""
    j = sc.ccl.scenario if scenario is None else scenario
    dates = world.training_dates
    return {rid: dates[(6 * i + j) % len(dates)]
            for i, rid in enumerate(robot_ids(sc.ccl.teachers, prefix))}


def plan_fleets(sc: Scenario, conds: list[Condition], run_id: str, hub: str,
                out_dir: Path) -> list[FleetPlan]:
    """One fleet per scenario j; a single-condition run keeps the plain robot ids."""
    world = World(sc.world, seed=sc.seed)
    sweep = sc.sweep is not None
    fleets = []
    for j in dict.fromkeys(c.scenario for c in conds):
        prefix = f"j{j}-" if sweep else ""
        sessions = plan_sessions(sc, world, j, prefix)
        cfgs = [RobotConfig(run=run_id, robot=rid, role="student" if i == 0 else "teacher",
                            index=i, hub=hub, out_dir=str(out_dir / "robots"), seed=sc.seed,
                            session=date, world=sc.world.model_dump(mode="json"),
                            learning=sc.learning, timeouts=sc.timeouts,
                            parent_pid=os.getpid(), scenario=j)
                for i, (rid, date) in enumerate(sessions.items())]
        for f in sc.faults:  # a mid-transfer kill is armed inside the teacher itself
            if f.kind == "kill" and f.mid_transfer:
                target = f.robot or f"{prefix}teacher{f.stage}"
                for cfg in cfgs:
                    if cfg.robot == target:
                        cfg.params["kill_on_program_stage"] = f.stage
        fleets.append(FleetPlan(j, f"{SUPERVISOR}-j{j}" if sweep else SUPERVISOR, cfgs,
                                [c for c in conds if c.scenario == j]))
    return fleets


Driver = Callable[[ZenohBus, Scenario, FleetPlan, RunState, Progress], None]


def up(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
       quiet: bool = False, driver: Driver | None = None, only: list[Condition] | None = None,
       rerun: Literal["off", "spawn", "save"] = "off", rerun_file: Path | None = None,
       command: str = "fleet up") -> int:
    """Run a scenario (every condition, or `only` these) end to end; return the exit code.

    Robots are spawned once per scenario j; `sweep.parallel` scenario fleets run at a time,
    each driven on its own thread through its own bus identity, so every bus identity sends
    in a deterministic order. `driver` talks to one ready fleet and must leave it shut down;
    the default runs its conditions (`fleet replay` passes one that re-sends a recording).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenario.toml").write_text(text)
    state = RunState(run_id or f"{sc.name}-{secrets.token_hex(4)}", out_dir)
    conds = only if only is not None else conditions(sc)
    progress = Progress(quiet=quiet)
    if rerun != "off":
        from fleet.rerun_live import open_view

        progress.view = open_view(state.run_id, rerun, rerun_file, progress.warn)
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    hub: ZenohBus | None = None
    buses: list[ZenohBus] = []
    code = EXIT_FAILED
    try:
        gate = open_hub(state.run_id, SUPERVISOR, out_dir / "robots")
        hub = gate.bus
        fleets = plan_fleets(sc, conds, state.run_id, gate.endpoint, out_dir)
        progress.plan(sc, [r for f in fleets for r in f.robots])
        progress.start(state.run_id, [r.robot for f in fleets for r in f.robots],
                       stages=len(conds) * (sc.ccl.teachers + 1))
        ready = _watch_ready(hub)
        wave = sc.sweep.parallel if sc.sweep is not None else 1
        for w in range(0, len(fleets), wave):
            group = fleets[w:w + wave]
            for f in group:
                f.procs = [launcher.spawn(c, out_dir / "robots", gate.robot_env())
                           for c in f.robots]
                state.robots.extend(f.procs)
            _wait_ready(ready, [p for f in group for p in f.procs], sc.timeouts.ready_s,
                        progress)
            for f in group:
                if f.driver_id != SUPERVISOR:
                    buses.append(gate.client(state.run_id, f.driver_id, out_dir / "robots"))
            drivers = {f.driver_id: (hub if f.driver_id == SUPERVISOR else
                                     next(b for b in buses if b.robot == f.driver_id))
                       for f in group}
            _run_drivers(group, drivers, driver or drive_conditions, sc, state, progress)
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
        for b in buses:
            b.close()
        if hub is not None:
            hub.close()
        _note_crashes(state)
        if state.status == "ok" and state.failures:
            state.status, code = "failed", EXIT_FAILED
        results = write_results(sc, text, state)
        if state.status == "ok" and sc.sweep is not None:
            _sweep_outputs(sc, state, progress, command)
        progress.finish(results, out_dir / "fleet.mcap")
        for s, h in old.items():
            signal.signal(s, h)
    return code


def _run_drivers(group: list[FleetPlan], buses: dict[str, ZenohBus], driver: Driver,
                 sc: Scenario, state: RunState, progress: Progress) -> None:
    """Drive the fleets of one wave, each on its own thread; re-raise the first failure."""
    errors: list[BaseException] = []

    def work(f: FleetPlan) -> None:
        try:
            driver(buses[f.driver_id], sc, f, state, progress)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread
            errors.append(e)

    if len(group) == 1:
        work(group[0])
    else:
        threads = [threading.Thread(target=work, args=(f,), daemon=True) for f in group]
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():
                t.join(0.2)  # short joins keep the main thread responsive to Ctrl-C
    if errors:
        raise errors[0]


def _sweep_outputs(sc: Scenario, state: RunState, progress: Progress, command: str) -> None:
    """results.csv always; the Fig. C plot, reference levels and claims summary."""
    from fleet import ccl_report

    rows = [r for r in state.stages if "strategy" in r]
    ccl_report.write_csv(rows, state.out_dir / "results.csv")
    progress.console.print("computing chance level and the supervised upper bound ...")
    levels = ccl_report.reference_levels(sc)
    (state.out_dir / "levels.json").write_text(json.dumps(levels, indent=1))
    if sc.sweep is not None and sc.sweep.p_encs:
        ccl_report.write_encoding_summary(rows, levels, state.out_dir / "summary.md",
                                          command=command)
        progress.console.print(f"wrote results.csv, summary.md in {state.out_dir}")
        return
    if sc.sweep is not None and sc.sweep.budgets_bytes:
        ccl_report.plot_budget(rows, levels, state.out_dir / "budget.png")
        ccl_report.write_budget_summary(rows, levels, state.out_dir / "summary.md",
                                        command=command)
        progress.console.print(f"wrote results.csv, budget.png, summary.md in {state.out_dir}")
        return
    ccl_report.plot_fig_c(rows, levels, state.out_dir / "fig_c.png")
    ccl_report.write_summary(rows, levels, state.out_dir / "summary.md", command=command)
    progress.console.print(f"wrote results.csv, fig_c.png, summary.md in {state.out_dir}")


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)


class _Ready:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.alive: set[str] = set()

    def on_change(self, robot: str, alive: bool) -> None:
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(robot)

    def snapshot(self) -> set[str]:
        with self.lock:
            return set(self.alive)


def _watch_ready(hub: ZenohBus) -> _Ready:
    ready = _Ready()
    hub.watch_alive(ready.on_change)
    return ready


def _wait_ready(ready: _Ready, procs: list[launcher.RobotProcess], timeout_s: float,
                progress: Progress) -> None:
    wanted = {p.id for p in procs}
    deadline = time.monotonic() + timeout_s
    shown: set[str] = set()
    while True:
        now_ready = ready.snapshot() & wanted
        for r in sorted(now_ready - shown):
            progress.joined(r)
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


def drive_conditions(bus: ZenohBus, sc: Scenario, fleet: FleetPlan, state: RunState,
                     progress: Progress) -> None:
    """For each condition: stage 0, then one encounter per teacher; then shut down.

    Faults of the scenario are injected into the first condition (docs/reliability.md).
    """
    injector = FaultInjector(sc, fleet, state)
    for ci, cond in enumerate(fleet.conditions):
        for stage in range(len(fleet.teachers) + 1):
            bus.stage = stage
            faults = injector.for_stage(stage) if ci == 0 and stage else []
            if stage == 0:
                body: m.Body = m.Evaluate(stage=0, strategy=cond.strategy)
            else:
                link, budget = stage_link(sc, stage, faults, cond)
                body = m.Encounter(teacher=fleet.teachers[stage - 1], stage=stage,
                                   strategy=cond.strategy, n=cond.n,
                                   p_enc=cond.p_enc or sc.ccl.p_enc,
                                   x_dense=sc.ccl.x_dense, p_k=sc.ccl.p_k, link=link,
                                   budget_aware=budget,
                                   duplicate=any(f.kind == "duplicate" for f in faults))
            progress.stage_started(stage, fleet.teachers[stage - 1] if stage else None)
            injector.inject(faults, stage)
            report = ask(bus, state, fleet.student, body, sc.timeouts.stage_s)
            if not isinstance(report, m.StageReport):
                raise RunFailed(f"{fleet.student} answered {type(report).__name__} "
                                "to a stage request")
            row = record_stage(state, progress, report, cond, student=fleet.student)
            injector.settle(faults, row)
    injector.resume_all()
    bus.stage = len(fleet.teachers) + 1
    for r, p in zip(fleet.robots, fleet.procs, strict=True):
        if p.exit_code() is None:
            ask(bus, state, r.robot, m.Shutdown(reason="run complete"), timeout=10.0)
    wait_exit(fleet.procs, sc.timeouts.shutdown_s)


def stage_link(sc: Scenario, stage: int, faults: list[Fault],
               cond: Condition | None = None) -> tuple[m.Link | None, bool]:
    """The encounter's link: the condition's budget, else the scenario's per-stage override
    or default link; then faults."""
    if cond is not None and cond.budget and sc.sweep is not None:
        w = sc.sweep.budget_window_s
        return m.Link(bandwidth_bps=cond.budget * 8 / w, window_s=w, seed=stage), True
    base = next((e for e in sc.encounters if e.stage == stage), None) or sc.link
    if base is None and not any(f.kind in ("partition", "drop") for f in faults):
        return None, False
    fields = base.model_dump(exclude={"stage", "budget_aware"}) if base is not None else {}
    link = m.Link(**fields, seed=stage)
    for f in faults:
        if f.kind == "partition":  # out of range for the whole encounter
            link = msgspec.structs.replace(link, window_s=1e-9)
        elif f.kind == "drop":
            link = msgspec.structs.replace(link, loss=f.loss)
    return link, bool(base is not None and base.budget_aware)


class FaultInjector:
    """Kills or stops robots on cue and writes down how each fault ended."""

    def __init__(self, sc: Scenario, fleet: FleetPlan, state: RunState) -> None:
        self.sc, self.fleet, self.state = sc, fleet, state
        self.procs = {p.id: p for p in fleet.procs}
        self.stopped: list[launcher.RobotProcess] = []
        self.timers: list[threading.Timer] = []

    def for_stage(self, stage: int) -> list[Fault]:
        return [f for f in self.sc.faults if f.stage == stage]

    def _target(self, f: Fault, stage: int) -> launcher.RobotProcess:
        rid = f.robot or self.fleet.teachers[stage - 1]
        if rid not in self.procs:
            raise RunFailed(f"fault {f.kind} names unknown robot {rid!r}")
        return self.procs[rid]

    def _hit(self, f: Fault, p: launcher.RobotProcess) -> None:
        if p.exit_code() is not None:
            return
        p.stopped = True  # injected on purpose: its exit is the fault, not a crash
        if f.kind == "kill":
            os.kill(p.pid, signal.SIGKILL)
        else:
            os.kill(p.pid, signal.SIGSTOP)
            self.stopped.append(p)

    def inject(self, faults: list[Fault], stage: int) -> None:
        for f in faults:
            entry = {"kind": f.kind, "stage": stage, "after_s": f.after_s,
                     "robot": self._target(f, stage).id if f.kind in ("kill", "stop") else None}
            with self.state.lock:
                self.state.faults.append(entry)
            if f.kind in ("kill", "stop"):
                p = self._target(f, stage)
                if f.mid_transfer:
                    p.stopped = True  # it will kill itself mid-transfer: no crash
                elif f.after_s:
                    t = threading.Timer(f.after_s, self._hit, (f, p))
                    t.daemon = True
                    t.start()
                    self.timers.append(t)
                else:
                    self._hit(f, p)

    def settle(self, faults: list[Fault], row: dict[str, object]) -> None:
        """Record how the stage ended under each of its faults."""
        with self.state.lock:
            for entry in self.state.faults:
                if entry["stage"] == row["stage"] and "outcome" not in entry:
                    entry.update(outcome=row["outcome"], pseudo_samples=row["pseudo_samples"],
                                 accuracy=row["accuracy"])

    def resume_all(self) -> None:
        """Stopped robots are continued so that they shut down in order."""
        for t in self.timers:
            t.cancel()
        for p in self.stopped:
            if p.exit_code() is None:
                os.kill(p.pid, signal.SIGCONT)


def record_stage(state: RunState, progress: Progress, report: m.StageReport,
                 cond: Condition | None, student: str = "") -> dict[str, object]:
    row: dict[str, object] = {"student": student}
    if cond is not None:
        row.update(strategy=cond.strategy, n=cond.n, scenario=cond.scenario,
                   budget=cond.budget, p_enc=cond.p_enc)
    row.update(stage=report.stage, teacher=report.teacher, accuracy=report.accuracy,
               macro_accuracy=report.macro_accuracy, pseudo_samples=report.pseudo_samples,
               bytes=report.payload_bytes, message_bytes=report.message_bytes,
               query_bytes=report.query_bytes, self_samples=report.self_samples,
               teacher_queries=report.teacher_queries, outcome=report.outcome,
               n_used=report.n_used, p_enc_used=report.p_enc_used, link=dict(report.link),
               known_classes=list(report.known_classes))
    with state.lock:
        state.stages.append(row)
    progress.stage_done(row)
    return row


def wait_exit(procs: list[launcher.RobotProcess], grace_s: float) -> None:
    """After the shutdown messages: every robot must exit on its own."""
    if not launcher.wait_all(procs, grace_s + 10.0):
        raise RunFailed("robots did not exit after shutdown")


def _note_crashes(state: RunState) -> None:
    for p in state.robots:
        code = p.exit_code()
        if code not in (0, None) and not p.stopped:
            state.failures.append({"robot": p.id, "exit_code": code,
                                   "stderr_tail": p.log_tail()})
