"""`fleet up` for `mode = "dsi"`: DSI nodes (+ aggregator) as processes, W checked exact.

The supervisor hosts the hub, spawns the nodes (and the aggregator in the star topology),
hands the sessions out as tasks in date order (session i to node i mod K), asks every node to
adopt the fleet's W and report accuracy, then checks in-process that the fleet's W equals the
centralised W of one `Statistics` over all the same data pooled, prints the difference and
writes it to results.json (`dsi.w_max_rel_diff`, `dsi.w_equal`). `[dsi] table = true` also
computes the learners' table (FT, Replay, ACIL, ACIL-REG) in-process with the experiment engine.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from agents.config import RobotConfig
from agents.dsi_node import RidgeTeacher as Teacher
from agents.dsi_node import evaluate, session_data, w_digest
from agents.learning.analytic import Statistics, entropy_filter
from bus_sim.bus import BusUnavailable
from bus_sim.world import World
from bus_sim.zenoh_bus import ZenohBus
from fleet import launcher
from fleet.hub import open_hub
from fleet.progress import Progress
from fleet.results import write_results
from fleet.scenario import Scenario
from fleet.supervisor import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_INVALID,
    EXIT_OK,
    SUPERVISOR,
    Interrupted,
    RunFailed,
    RunState,
    _note_crashes,
    _raise_interrupted,
    _wait_ready,
    _watch_ready,
    wait_exit,
)
from protocol import dsi, keys
from protocol import messages as m
from protocol import stats as wire
from protocol.envelope import DEFAULT_MAX_BYTES, ProtocolError
from recordings.mcap_io import iter_fleet

AGGREGATOR = "aggregator"
ENVELOPE_MARGIN = 4096  # envelope + msgpack framing around the array bytes (measured < 300 B)


def node_ids(k: int) -> list[str]:
    return [f"dsi{i}" for i in range(k)]


@dataclass
class DsiPlan:
    """The robots of a DSI run and who gets which session."""

    robots: list[RobotConfig]
    nodes: list[str]
    aggregator: str | None
    dates: list[str]  # the sessions driven, in date order
    assignment: dict[int, str]  # session index -> node id
    procs: list[launcher.RobotProcess] = field(default_factory=list)


@dataclass
class DsiOutcome:
    """What the fleet reported: per-session rows, per-node evaluations, the W it served."""

    sessions: list[dict[str, Any]] = field(default_factory=list)
    evals: dict[str, dict[str, Any]] = field(default_factory=dict)
    models: dict[str, np.ndarray] = field(default_factory=dict)  # robot -> W it served
    rounds: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # every evaluation


def plan(sc: Scenario, run_id: str, hub: str, out_dir: Path) -> DsiPlan:
    d = sc.dsi
    world = World(sc.world, seed=sc.seed)
    dates = list(world.training_dates)[: d.sessions]
    nodes = node_ids(d.nodes)
    assignment = {i: nodes[k] for i, k in d.assignment().items()}
    agg = AGGREGATOR if d.topology == "star" else None
    params = {"dsi": d.model_dump(mode="json"), "peers": nodes, "aggregator": agg}
    common = dict(run=run_id, hub=hub, out_dir=str(out_dir / "robots"), seed=sc.seed,
                  world=sc.world.model_dump(mode="json"), learning=sc.learning,
                  timeouts=sc.timeouts, parent_pid=os.getpid(), params=params)
    cfgs = []
    if agg is not None:
        cfgs.append(RobotConfig(robot=agg, role="aggregator", index=0, session="", **common))
    for k, rid in enumerate(nodes):
        mine = ",".join(dates[i] for i, r in assignment.items() if r == rid)
        cfgs.append(RobotConfig(robot=rid, role="dsi", index=k + 1, session=mine, **common))
    return DsiPlan(cfgs, nodes, agg, dates, assignment)


def size_check(sc: Scenario) -> list[str]:
    """Every message the plan sends must fit the receivers' limit (16 MiB); else why not."""
    d = sc.dsi
    world = World(sc.world, seed=sc.seed)
    D, C = world.cfg.descriptor_dim, world.s2_num_classes(d.pattern)
    ydt = "idx32" if d.labels == "truth" else "<f8"
    per_node = -(-d.sessions // d.nodes)  # sessions of the busiest node
    count = d.train_per_session * (1 if d.topology == "star" else per_node)
    mode, nbytes = wire.predicted_bytes(D, C, count,
                                        raw_dtypes=(("<f4", ydt) if d.allow_raw else None))
    problems = []
    what = "per-session" if d.topology == "star" else "cumulative (p2p)"
    if nbytes + ENVELOPE_MARGIN > DEFAULT_MAX_BYTES:
        problems.append(
            f"a {what} statistics message would be {mode} {nbytes} B (D = {D}, C = {C}, "
            f"{count} samples) > the receivers' {DEFAULT_MAX_BYTES} B limit; lower "
            "[world] descriptor_dim or [dsi] train_per_session, or use topology = 'star'")
    if 8 * D * C + ENVELOPE_MARGIN > DEFAULT_MAX_BYTES:
        problems.append(f"W would be {8 * D * C} B > {DEFAULT_MAX_BYTES} B")
    return problems


Driver = Callable[[ZenohBus, Scenario, DsiPlan, RunState, Progress, DsiOutcome], None]


def _query(bus: ZenohBus, robot: str, endpoint_: str, body: m.Body, timeout: float) -> m.Body:
    try:
        _, reply = bus.request(robot, endpoint_, body, timeout=timeout)
    except BusUnavailable as e:
        raise RunFailed(f"{robot} did not answer: {e.detail}") from None
    except ProtocolError as e:
        raise RunFailed(f"{robot}/{endpoint_} refused {type(body).__name__}: {e}") from None
    return reply


def record(out: DsiOutcome, robot: str, reply: m.Body, progress: Progress) -> None:
    """File one reply of the fleet (shared by the live driver and the replay driver)."""
    if isinstance(reply, dsi.DsiSessionReport):
        row = {"node": robot, **{f: getattr(reply, f) for f in reply.__struct_fields__}}
        out.sessions.append(row)
        if progress._stages is not None:  # the bar counts sessions
            progress._bar.advance(progress._stages)
        sent = (f"sent {reply.encoding} {reply.message_bytes} B, aggregator total "
                f"{reply.total_count}" if reply.message_bytes else
                f"holds {reply.encoding or 'nothing'} {reply.payload_bytes} B for its peers")
        progress.console.log(f"session {reply.session:2d} ({reply.date}) -> {robot}: "
                             f"{reply.admitted} samples, {sent}")
    elif isinstance(reply, dsi.DsiEvalReport):
        out.evals[robot] = {f: getattr(reply, f) for f in reply.__struct_fields__}
        out.rounds.append((robot, out.evals[robot]))
        progress.console.log(f"{robot}: W of {reply.count} samples, accuracy "
                             f"{reply.accuracy:.3f} on {reply.test_samples} own test frames")
    elif isinstance(reply, dsi.ModelReply):
        out.models[robot] = np.frombuffer(reply.W, "<f8").reshape(reply.dim, reply.classes)


def drive(bus: ZenohBus, sc: Scenario, p: DsiPlan, state: RunState, progress: Progress,
          out: DsiOutcome) -> None:
    """Sessions in date order, one task each; then every node adopts W; then shut down."""
    t = sc.timeouts
    for i, date in enumerate(p.dates):
        bus.stage = i + 1
        node = p.assignment[i]
        reply = _query(bus, node, keys.CONTROL, dsi.DsiSession(session=i, date=date), t.stage_s)
        if not isinstance(reply, dsi.DsiSessionReport):
            raise RunFailed(f"{node} answered {type(reply).__name__} to a session")
        record(out, node, reply, progress)
        for f in sc.faults:
            if f.kind == "restart" and f.stage == i + 1 and p.aggregator:
                _restart_aggregator(sc, p, state, progress, stage=i + 1)
        k = sc.dsi.eval_every
        if k and (i + 1) % k == 0 and i + 1 < len(p.dates):  # the accuracy curve
            for n in p.nodes:
                record(out, n, _query(bus, n, keys.CONTROL, dsi.DsiEvaluate(), t.stage_s),
                       progress)
    bus.stage = len(p.dates) + 1
    for node in p.nodes:
        record(out, node, _query(bus, node, keys.CONTROL, dsi.DsiEvaluate(), t.stage_s),
               progress)
    for robot in [p.aggregator] if p.aggregator else p.nodes:
        record(out, robot, _query(bus, robot, keys.MODEL, dsi.ModelQuery(), t.query_s),
               progress)
    bus.stage = len(p.dates) + 2
    for r in p.robots:
        _query(bus, r.robot, keys.CONTROL, m.Shutdown(reason="run complete"), 10.0)
    wait_exit(p.procs, t.shutdown_s)


def _restart_aggregator(sc: Scenario, p: DsiPlan, state: RunState, progress: Progress, *,
                        stage: int) -> None:
    """Fault: SIGKILL the aggregator after session `stage` was acknowledged, start a new
    one from the same config; it must reload its durable total and end with the same W."""
    i = next(k for k, pr in enumerate(p.procs) if pr.id == p.aggregator)
    old = p.procs[i]
    old.stopped = True  # the fault, not a crash
    os.kill(old.pid, signal.SIGKILL)
    old.popen.wait(timeout=10)
    robots = Path(old.log_path).parent
    for suffix in (".mcap", ".log"):  # keep the dead incarnation's files beside the new ones
        f = robots / f"{old.id}{suffix}"
        if f.exists():
            f.rename(robots / f"{old.id}.killed-{stage}{suffix}")
    ready = state.ready  # type: ignore[attr-defined]
    deadline = time.monotonic() + 10
    while old.id in ready.snapshot() and time.monotonic() < deadline:
        time.sleep(0.02)  # its liveliness token must be gone before the new one counts
    new = launcher.spawn(old.cfg, robots, state.robot_env)  # type: ignore[attr-defined]
    p.procs[i] = new
    state.robots.append(new)
    _wait_ready(ready, [new], sc.timeouts.ready_s, progress)
    with state.lock:
        state.faults.append({"kind": "restart", "robot": old.id, "stage": stage,
                             "killed_pid": old.pid, "killed_exit_code": old.exit_code(),
                             "new_pid": new.pid})


def up_dsi(sc: Scenario, text: str, out_dir: Path, *, run_id: str | None = None,
           quiet: bool = False, driver: Driver | None = None) -> int:
    """Run a DSI scenario end to end; return the exit code (0 ok and W exact, 1 failed)."""
    progress = Progress(quiet=quiet)
    problems = size_check(sc)
    if run_id is not None:
        try:
            keys.check_id(run_id, "run id")
        except ValueError as e:
            problems.append(str(e))
    if problems:
        for msg in problems:
            progress.console.print(f"[red]fleet: invalid DSI run[/]: {msg}")
        return EXIT_INVALID
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "scenario.toml").write_text(text)
    state = RunState(run_id or f"{sc.name}-{secrets.token_hex(4)}", out_dir)
    outcome = DsiOutcome()
    old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
    hub: ZenohBus | None = None
    code = EXIT_FAILED
    t0 = time.perf_counter()
    check: dict[str, Any] = {}
    try:
        gate = open_hub(state.run_id, SUPERVISOR, out_dir / "robots")  # admits members only
        hub = gate.bus
        p = plan(sc, state.run_id, gate.endpoint, out_dir)
        progress.start(state.run_id, [r.robot for r in p.robots], stages=len(p.dates))
        ready = _watch_ready(hub)
        state.ready, state.robot_env = ready, gate.robot_env()  # type: ignore[attr-defined]
        p.procs = [launcher.spawn(c, out_dir / "robots", gate.robot_env()) for c in p.robots]
        state.robots.extend(p.procs)
        _wait_ready(ready, p.procs, sc.timeouts.ready_s, progress)
        (driver or drive)(hub, sc, p, state, progress, outcome)
        state.status = "ok"
        code = EXIT_OK
    except Interrupted:
        state.status, code = "interrupted", EXIT_INTERRUPTED
    except RunFailed as e:
        state.status, code = "failed", EXIT_FAILED
        state.failures.append({"robot": None, "error": str(e)})
    finally:
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)  # finish the logs even on a second Ctrl-C
        launcher.stop_all(state.robots, sc.timeouts.shutdown_s)
        if hub is not None:
            hub.close()
        _note_crashes(state)
        if state.status == "ok" and state.failures:
            state.status, code = "failed", EXIT_FAILED
        fleet_seconds = time.perf_counter() - t0
        if state.status == "ok":
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, _raise_interrupted)
            try:
                check = exactness(sc, outcome, progress)
                if not check["w_equal"]:
                    state.status, code = "failed", EXIT_FAILED
                    state.failures.append({"robot": None, "error": "fleet W differs from the "
                                           f"centralised W by {check['w_max_rel_diff']:.3g}"})
            except Interrupted:
                state.status, code = "interrupted", EXIT_INTERRUPTED
            except (ValueError, KeyError) as e:  # the fleet's reports do not add up
                state.status, code = "failed", EXIT_FAILED
                state.failures.append({"robot": None, "error": f"W check failed: {e}"})
            finally:
                for s in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(s, signal.SIG_IGN)
        results = write_results(sc, text, state)
        results["dsi"] = summary(sc, outcome, check, out_dir / "fleet.mcap", fleet_seconds)
        (out_dir / "results.json").write_text(json.dumps(results, indent=1))
        # The terminal table: one row per node's evaluation (results.json keeps `dsi`).
        rows = [{"stage": len(outcome.sessions) + 1, "teacher": r, "accuracy": e["accuracy"],
                 "macro_accuracy": _macro(e["class_correct"], e["class_total"]),
                 "pseudo_samples": e["count"], "bytes": e["fetched_bytes"],
                 "message_bytes": e["fetched_bytes"]} for r, e in outcome.evals.items()]
        progress.finish({**results, "stages": rows}, out_dir / "fleet.mcap")
        _print_summary(progress, results["dsi"])
        for s, h in old.items():
            signal.signal(s, h)
    if code == EXIT_OK and sc.dsi.table:
        old = {s: signal.signal(s, _raise_interrupted) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            write_table(sc, out_dir, progress)
        except Interrupted:
            code = EXIT_INTERRUPTED
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    return code


# ---------------------------------------------------------------------- exactness


def centralised(sc: Scenario, sessions: list[int]) -> tuple[Statistics, list[tuple[Any, Any]]]:
    """One Statistics over every session's training frames pooled (the batch of App. A),
    and every session's test frames; built in-process from the same seed."""
    d = sc.dsi
    world = World(sc.world, seed=sc.seed)
    teacher = Teacher(world, d, sc.seed) if d.labels == "teacher" else None
    dates = world.training_dates
    data = [session_data(world, i, dates[i], d, sc.seed) for i in sessions]
    X = np.concatenate([s.X_train for s in data])
    y = np.concatenate([s.y_train for s in data])
    pooled = Statistics(X.shape[1], world.s2_num_classes(d.pattern), keep_raw=False)
    if teacher is None:
        pooled.update(X, y)
    else:
        P = teacher.probs(X)
        keep = np.ones(len(P), bool) if d.tau is None else entropy_filter(P, d.tau)
        pooled.update(X[keep], P[keep])
    return pooled, [(s.X_test, s.y_test) for s in data]


def rel_diff(A: np.ndarray, B: np.ndarray) -> float:
    """max |A - B| / max |B| (0 when both are 0)."""
    scale = float(np.max(np.abs(B))) if B.size else 0.0
    diff = float(np.max(np.abs(A - B))) if A.size else 0.0
    return diff / scale if scale > 0 else diff


def exactness(sc: Scenario, out: DsiOutcome, progress: Progress) -> dict[str, Any]:
    """Compare every W the fleet served with the centralised W; also every node's digest."""
    sessions = sorted(r["session"] for r in out.sessions)
    progress.console.print(f"centralised reference: pooling {len(sessions)} sessions "
                           "in-process ...")
    pooled, tests = centralised(sc, sessions)
    W_c = pooled.solve(sc.dsi.lam)
    diffs = {robot: rel_diff(W, W_c) for robot, W in sorted(out.models.items())}
    digests = {w_digest(W) for W in out.models.values()}
    node_digests = {e["w_digest"] for e in out.evals.values()}
    worst = max(diffs.values()) if diffs else float("inf")
    same = len(digests) == 1 and node_digests == digests
    ref = evaluate(W_c, tests)
    counts = {r: e["count"] for r, e in out.evals.items()}
    return {"w_max_rel_diff": worst, "w_rtol": sc.dsi.w_rtol,
            "w_equal": bool(diffs) and worst <= sc.dsi.w_rtol and same and
            all(c == pooled.count for c in counts.values()),
            "w_rel_diff_by_robot": diffs, "same_w_everywhere": same,
            "pooled_count": pooled.count, "count_by_node": counts,
            "centralised_accuracy": ref["accuracy"],
            "centralised_macro_accuracy": _macro(ref["class_correct"], ref["class_total"])}


def _macro(correct: dict, total: dict) -> float:
    return float(np.mean([correct[c] / total[c] for c in total])) if total else 0.0


def summary(sc: Scenario, out: DsiOutcome, check: dict[str, Any], mcap: Path,
            fleet_seconds: float) -> dict[str, Any]:
    """results.json's `dsi` section: the check, per-message encodings and bytes, accuracy."""
    world = World(sc.world, seed=sc.seed)
    D, C = world.cfg.descriptor_dim, world.s2_num_classes(sc.dsi.pattern)
    correct: dict[int, int] = {}
    total: dict[int, int] = {}
    for e in out.evals.values():
        for c, v in e["class_correct"].items():
            correct[int(c)] = correct.get(int(c), 0) + v
        for c, v in e["class_total"].items():
            total[int(c)] = total.get(int(c), 0) + v
    n_test = sum(e["test_samples"] for e in out.evals.values())
    curve = []  # one point per evaluation round: every node's W has the same sample count
    for _robot, e in out.rounds:
        if not curve or curve[-1]["count"] != e["count"]:
            curve.append({"count": e["count"], "messages": e["messages"], "nodes": 0,
                          "test_samples": 0, "correct": 0})
        pt = curve[-1]
        pt["nodes"] += 1
        pt["test_samples"] += e["test_samples"]
        pt["correct"] += e["correct"]
    for pt in curve:
        pt["accuracy"] = pt["correct"] / pt["test_samples"] if pt["test_samples"] else 0.0
    fleet_acc = sum(e["correct"] for e in out.evals.values()) / n_test if n_test else 0.0
    return {"topology": sc.dsi.topology, "nodes": sc.dsi.nodes, "dim": D, "classes": C,
            "lam": sc.dsi.lam, "fleet_seconds": round(fleet_seconds, 2),
            **check, "fleet_accuracy": fleet_acc, "fleet_macro_accuracy": _macro(correct, total),
            "dense_bytes": wire.dense_nbytes(D, C), "naive_bytes": wire.naive_nbytes(D, C),
            "curve": curve, "sessions": out.sessions, "evals": out.evals,
            "messages": stats_messages(mcap) if mcap.exists() else []}


def stats_messages(mcap: Path) -> list[dict[str, Any]]:
    """Every statistics message in the recording: sender, its seq, encoding, bytes."""
    rows = []
    for r in iter_fleet(mcap):
        env = msgpack.unpackb(r.data, strict_map_key=False)
        if env[1] in (dsi.STATS_DENSE, dsi.STATS_RAW):
            body = env[8]
            rows.append({"src": env[3], "dst": env[4], "seq": body["seq"], "kind": env[1],
                         "count": body["count"], "message_bytes": len(r.data),
                         "payload_bytes": sum(len(v) for v in body.values()
                                              if isinstance(v, bytes))})
    return rows


def _print_summary(progress: Progress, s: dict[str, Any]) -> None:
    con = progress.console
    kinds: dict[str, list[int]] = {}
    for r in s["messages"]:
        kinds.setdefault(r["kind"], []).append(r["message_bytes"])
    for kind, sizes in sorted(kinds.items()):
        con.print(f"{kind}: {len(sizes)} messages, {sum(sizes)} B (max {max(sizes)} B; dense "
                  f"would be {s['dense_bytes']} B, naive D²+DC floats {s['naive_bytes']} B)")
    if "w_equal" not in s:
        con.print("[red]W not checked[/] (the fleet did not finish)")
        return
    verdict = "[green]EQUAL[/]" if s["w_equal"] else "[red]DIFFERENT[/]"
    con.print(f"fleet W vs centralised W (D = {s['dim']}, C = {s['classes']}, "
              f"{s['pooled_count']} samples): max relative difference "
              f"{s['w_max_rel_diff']:.3g} (bound {s['w_rtol']:g}), same W on every robot: "
              f"{s['same_w_everywhere']} -> {verdict}")
    if len(s["curve"]) > 1:
        con.print("fleet accuracy on the test frames of every session so far: " + ", ".join(
            f"{p['messages']} msgs {p['accuracy']:.3f}" for p in s["curve"]))
    con.print(f"accuracy of the fleet's W on all test frames: {s['fleet_accuracy']:.4f} "
              f"(centralised W: {s['centralised_accuracy']:.4f}); macro "
              f"{s['fleet_macro_accuracy']:.4f}")


# ---------------------------------------------------------------------- learners' table


def write_table(sc: Scenario, out_dir: Path, progress: Progress) -> Path:
    """The learners' comparison (in-process engine): rows FT, Replay, ACIL, ACIL-REG, cells
    mean ± sd over the S2 Patterns, one column per simulated backbone -> <out>/table.md."""
    import torch

    from agents.learning.analytic.experiment import (
        default_methods,
        run_protocol,
        table_markdown,
        world_tasks,
    )

    torch.set_num_threads(1)
    d = sc.dsi
    world = World(sc.world.model_copy(update={"descriptor_dim": d.table_descriptor_dim}),
                  seed=sc.seed)
    patterns = tuple(range(1, len(world.cfg.s2_patterns) + 1))
    summary_: dict[str, dict[str, dict[str, list[float]]]] = {}
    t0 = time.perf_counter()
    for b in d.table_backbones:
        progress.console.print(f"table: {b} ({d.table_descriptor_dim}-d), {d.sessions} sessions")
        tasks, classes = world_tasks(world, b, patterns=patterns, sessions=d.sessions,
                                     train_per_session=d.train_per_session,
                                     test_per_session=d.test_per_session, seed=sc.seed)
        res = run_protocol(tasks, classes, default_methods(), seed=sc.seed,
                           eval_at=[len(tasks) - 1], log=progress.console.print)
        summary_[b] = {k: {"avg_acc": r.final()[0].tolist(), "macro_acc": r.final()[1].tolist()}
                       for k, r in res.items()}
    elapsed = time.perf_counter() - t0
    path = out_dir / "table.md"
    path.write_text(
        "# DSI learners on the simulated world (generated by `fleet up`)\n\n"
        f"In-process comparison (agents.learning.analytic.experiment.run_protocol), not over "
        f"the bus; the fleet part of this run proves the distributed statistics exact.\n"
        f"{len(patterns)} S2 Patterns x {d.sessions} sessions; {d.train_per_session} train / "
        f"{d.test_per_session} test frames per session; descriptors {d.table_descriptor_dim}-d; "
        f"seed {sc.seed}; wall time {elapsed:.0f} s.\n\n"
        "## Average accuracy (%) after the final session, mean ± sd over the Patterns\n\n"
        + table_markdown(summary_, "avg_acc")
        + "\n\n## Macro accuracy (%) after the final session, mean ± sd over the Patterns\n\n"
        + table_markdown(summary_, "macro_acc") + "\n")
    (out_dir / "table.json").write_text(json.dumps(summary_, indent=1))
    progress.console.print(path.read_text())
    return path
