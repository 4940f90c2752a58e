"""Is the fleet's W the centralised W? Appendix A's exactness, checked in-process."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from agents.dsi_node import Teacher, evaluate, session_data, w_digest
from agents.learning.analytic import Statistics, entropy_filter
from bus_sim.world import World
from fleet.dsi.plan import DsiPlan
from fleet.progress import Progress
from fleet.scenario import Scenario
from protocol import dsi
from protocol import stats as wire
from recordings.mcap_io import iter_fleet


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


def exactness(sc: Scenario, out: DsiPlan, progress: Progress) -> dict[str, Any]:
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
            "centralised_macro_accuracy": macro_accuracy(ref["class_correct"], ref["class_total"])}


def macro_accuracy(correct: dict, total: dict) -> float:
    return float(np.mean([correct[c] / total[c] for c in total])) if total else 0.0


def summary(sc: Scenario, out: DsiPlan, check: dict[str, Any], mcap: Path,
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
            **check, "fleet_accuracy": fleet_acc,
            "fleet_macro_accuracy": macro_accuracy(correct, total),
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
