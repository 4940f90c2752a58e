"""Driving a DSI group: units in date order, then every node adopts W, then shut down."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np

from bus_sim.zenoh_bus import ZenohBus
from fleet.modes.dsi.plan import DsiPlan
from fleet.run.context import Group, RunContext, RunFailed
from fleet.view.terminal import Progress
from protocol import dsi, keys
from protocol import messages as m


def drive(run: RunContext, bus: ZenohBus, group: Group) -> None:
    """Units in date order, one task each (the late node joins on time; restart faults after
    their stage); then every node adopts W; then shut down."""
    p: DsiPlan = group.plan
    sc, t = run.sc, run.sc.timeouts
    units = p.units
    for u, date, shard in units:
        i = u // p.shards
        if p.late is not None and shard == 0 and i == p.late_after:
            join_late(run, group)
            p.joined[p.late] = u
        bus.stage = u + 1
        node = p.assignment[u]
        reply = run.request(bus, node, keys.CONTROL,
                            dsi.DsiSession(session=i, date=date, shard=shard), t.stage_s)
        if not isinstance(reply, dsi.DsiSessionReport):
            raise RunFailed(f"{node} answered {type(reply).__name__} to a session")
        record(p, node, reply, run.progress)
        for f in sc.faults:
            if f.kind == "restart" and f.stage == u + 1:
                restart(run, group, f.robot or p.aggregator or "", stage=u + 1)
        k = sc.dsi.eval_every
        if k and (u + 1) % (k * p.shards) == 0 and u + 1 < len(units):  # accuracy curve
            evaluate_all(run, bus, p, live(group))
            keep_model(run, bus, p, u + 1)
    bus.stage = len(units) + 1
    evaluate_all(run, bus, p, p.nodes)
    keep_model(run, bus, p, len(units))
    for robot in [p.aggregator] if p.aggregator else p.nodes:
        record(p, robot, run.request(bus, robot, keys.MODEL, dsi.ModelQuery(), t.query_s),
               run.progress)
    bus.stage = len(units) + 2
    run.shutdown(bus, group)


def live(group: Group) -> list[str]:
    """The nodes started so far (a late node is not asked before it joined)."""
    p: DsiPlan = group.plan
    started = {c.robot for c in group.robots}
    return [n for n in p.nodes if n in started]


def evaluate_all(run: RunContext, bus: ZenohBus, p: DsiPlan, nodes: list[str]) -> None:
    """Every node adopts W; p2p nodes first wait for every increment published so far."""
    body = dsi.DsiEvaluate(expect=dict(sorted(p.last_seq.items())))
    for n in nodes:
        record(p, n, run.request(bus, n, keys.CONTROL, body, run.sc.timeouts.stage_s),
               run.progress)


def keep_model(run: RunContext, bus: ZenohBus, p: DsiPlan, units_done: int) -> None:
    """[dsi] keep_models: the aggregator's W as served now (after `units_done` units), for
    the run's models.npz (a study evaluates every one; docs/dsi.md)."""
    if not run.sc.dsi.keep_models or p.aggregator is None:
        return
    reply = run.request(bus, p.aggregator, keys.MODEL, dsi.ModelQuery(), run.sc.timeouts.query_s)
    if not isinstance(reply, dsi.ModelReply):
        raise RunFailed(f"{p.aggregator} answered {type(reply).__name__} to model.query")
    W = np.frombuffer(reply.W, "<f8").reshape(reply.dim, reply.classes)
    p.kept.append((units_done, reply.count, W))


def record(p: DsiPlan, robot: str, reply: m.Body, progress: Progress) -> None:
    """File one reply of the fleet (shared by the live driver and the replay driver)."""
    if isinstance(reply, dsi.DsiSessionReport):
        row = {"node": robot, **{f: getattr(reply, f) for f in reply.__struct_fields__}}
        p.sessions.append(row)
        if reply.seq >= 0:
            p.last_seq[robot] = reply.seq
        progress.advance()  # the bar counts units
        total = (f", aggregator total {reply.total_count}" if reply.total_count >= 0 else "")
        sent = (f"published {reply.encoding} {reply.message_bytes} B in {reply.chunks} "
                f"samples{total}" if reply.message_bytes else "published nothing")
        held = f", {reply.withheld} held back" if reply.withheld else ""
        progress.console.log(f"session {reply.session:2d} ({reply.date}) -> {robot}: "
                             f"{reply.admitted} samples{held}, {sent}")
    elif isinstance(reply, dsi.DsiEvalReport):
        p.evals[robot] = {f: getattr(reply, f) for f in reply.__struct_fields__}
        p.rounds.append((robot, p.evals[robot]))
        progress.console.log(f"{robot}: W of {reply.count} samples, accuracy "
                             f"{reply.accuracy:.3f} on {reply.test_samples} own test frames")
    elif isinstance(reply, dsi.ModelReply):
        p.models[robot] = np.frombuffer(reply.W, "<f8").reshape(reply.dim, reply.classes)


def join_late(run: RunContext, group: Group) -> None:
    """Start the late node now: it catches up from its peers' (or the aggregator's) caches."""
    for cfg in group.later:
        proc = run.spawn(cfg)
        group.robots.append(cfg)
        group.procs.append(proc)
        run.wait_ready([proc])
        run.progress.console.log(f"{cfg.robot} joined late")
    group.later = []


def restart(run: RunContext, group: Group, robot: str, *, stage: int) -> None:
    """Fault: SIGKILL `robot` after unit `stage` was reported (and acknowledged), start a new
    one from the same config; it must rebuild its state from its durable file (the
    aggregator's total, a node's journal) and the fleet end with the same W."""
    i = next((k for k, pr in enumerate(group.procs) if pr.id == robot), None)
    if i is None:
        raise RunFailed(f"restart fault: no running robot {robot!r}")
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
