"""Driving a DSI group: sessions in date order, then every node adopts W, then shut down."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np

from bus_sim.zenoh_bus import ZenohBus
from fleet.dsi.plan import DsiPlan
from fleet.progress import Progress
from fleet.run import FleetRun
from fleet.run_types import Group, RunFailed
from protocol import dsi, keys
from protocol import messages as m


def drive(run: FleetRun, bus: ZenohBus, group: Group) -> None:
    """Sessions in date order, one task each; then every node adopts W; then shut down."""
    p: DsiPlan = group.plan
    sc, t = run.sc, run.sc.timeouts
    for i, date in enumerate(p.dates):
        bus.stage = i + 1
        node = p.assignment[i]
        reply = run.request(bus, node, keys.CONTROL, dsi.DsiSession(session=i, date=date),
                            t.stage_s)
        if not isinstance(reply, dsi.DsiSessionReport):
            raise RunFailed(f"{node} answered {type(reply).__name__} to a session")
        record(p, node, reply, run.progress)
        for f in sc.faults:
            if f.kind == "restart" and f.stage == i + 1 and p.aggregator:
                restart_aggregator(run, group, stage=i + 1)
        k = sc.dsi.eval_every
        if k and (i + 1) % k == 0 and i + 1 < len(p.dates):  # the accuracy curve
            for n in p.nodes:
                record(p, n, run.request(bus, n, keys.CONTROL, dsi.DsiEvaluate(), t.stage_s),
                       run.progress)
    bus.stage = len(p.dates) + 1
    for node in p.nodes:
        record(p, node, run.request(bus, node, keys.CONTROL, dsi.DsiEvaluate(), t.stage_s),
               run.progress)
    for robot in [p.aggregator] if p.aggregator else p.nodes:
        record(p, robot, run.request(bus, robot, keys.MODEL, dsi.ModelQuery(), t.query_s),
               run.progress)
    bus.stage = len(p.dates) + 2
    run.shutdown(bus, group)


def record(p: DsiPlan, robot: str, reply: m.Body, progress: Progress) -> None:
    """File one reply of the fleet (shared by the live driver and the replay driver)."""
    if isinstance(reply, dsi.DsiSessionReport):
        row = {"node": robot, **{f: getattr(reply, f) for f in reply.__struct_fields__}}
        p.sessions.append(row)
        progress.advance()  # the bar counts sessions
        sent = (f"sent {reply.encoding} {reply.message_bytes} B, aggregator total "
                f"{reply.total_count}" if reply.message_bytes else
                f"holds {reply.encoding or 'nothing'} {reply.payload_bytes} B for its peers")
        progress.console.log(f"session {reply.session:2d} ({reply.date}) -> {robot}: "
                             f"{reply.admitted} samples, {sent}")
    elif isinstance(reply, dsi.DsiEvalReport):
        p.evals[robot] = {f: getattr(reply, f) for f in reply.__struct_fields__}
        p.rounds.append((robot, p.evals[robot]))
        progress.console.log(f"{robot}: W of {reply.count} samples, accuracy "
                             f"{reply.accuracy:.3f} on {reply.test_samples} own test frames")
    elif isinstance(reply, dsi.ModelReply):
        p.models[robot] = np.frombuffer(reply.W, "<f8").reshape(reply.dim, reply.classes)


def restart_aggregator(run: FleetRun, group: Group, *, stage: int) -> None:
    """Fault: SIGKILL the aggregator after session `stage` was acknowledged, start a new
    one from the same config; it must reload its durable total and end with the same W."""
    p: DsiPlan = group.plan
    i = next(k for k, pr in enumerate(group.procs) if pr.id == p.aggregator)
    old = group.procs[i]
    old.stopped = True  # the fault, not a crash
    os.kill(old.pid, signal.SIGKILL)
    old.popen.wait(timeout=10)
    robots = Path(old.log_path).parent
    for suffix in (".mcap", ".log"):  # keep the dead incarnation's files beside the new ones
        f = robots / f"{old.id}{suffix}"
        if f.exists():
            f.rename(robots / f"{old.id}.killed-{stage}{suffix}")
    run.wait_gone(old.id)  # its liveliness token must be gone before the new one counts
    new = run.spawn(old.cfg)
    group.procs[i] = new
    run.wait_ready([new])
    with run.state.lock:
        run.state.faults.append({"kind": "restart", "robot": old.id, "stage": stage,
                                 "killed_pid": old.pid, "killed_exit_code": old.exit_code(),
                                 "new_pid": new.pid})
