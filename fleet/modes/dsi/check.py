"""Is the fleet's W the centralised W? Appendix A's exactness, checked in-process."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from agents.learning.analytic.dsi_learner import solve
from agents.learning.analytic.fleet_data import (
    evaluate,
    feature_dim,
    num_classes,
    reference,
    rel_diff,
    w_digest,
)
from bus_sim.world import World
from fleet.modes.dsi.plan import DsiPlan
from fleet.scenario import Scenario
from fleet.view.terminal import Progress
from protocol import dsi
from protocol import stats as wire
from recordings.mcap_io import iter_fleet


def exactness(sc: Scenario, out: DsiPlan, progress: Progress) -> dict[str, Any]:
    """Compare every W the fleet served with the centralised W of the same released samples
    (star: every node must also hold the aggregator's W bit for bit; p2p: each node sums in
    the order increments reached it, so each W is checked on its own)."""
    units = list(range(len(out.sessions)))  # units are driven in order, each reported once
    progress.console.print(f"centralised reference: pooling {len(units)} units in-process ...")
    ccl = sc.learning.experiment_config() if sc.dsi.labels == "ccl_teacher" else None
    ref = reference(World(sc.world, seed=sc.seed), sc.dsi, sc.seed, units, ccl_cfg=ccl)
    W_c = solve(sc.dsi.learner, ref.pooled, sc.dsi.lam)  # the fleet's learner
    diffs = {robot: rel_diff(W, W_c) for robot, W in sorted(out.models.items())}
    digests = {w_digest(W) for W in out.models.values()}
    node_digests = {e["w_digest"] for e in out.evals.values()}
    worst = max(diffs.values()) if diffs else float("inf")
    same = len(digests) == 1 and node_digests == digests
    served = node_digests <= digests  # every node holds a W that was checked
    acc = evaluate(W_c, ref.tests)
    counts = {r: e["count"] for r, e in out.evals.items()}
    withheld = sum(ref.withheld.values())
    admitted_diff = (rel_diff(solve(sc.dsi.learner, ref.admitted, sc.dsi.lam), W_c)
                     if withheld else 0.0)
    return {"w_max_rel_diff": worst, "w_rtol": sc.dsi.w_rtol,
            "w_equal": bool(diffs) and worst <= sc.dsi.w_rtol and served
            and (same or sc.dsi.topology == "p2p")
            and all(c == ref.pooled.count for c in counts.values()),
            "w_rel_diff_by_robot": diffs, "same_w_everywhere": same,
            "pooled_count": ref.pooled.count, "count_by_node": counts,
            "admitted_count": ref.admitted.count, "withheld_at_end": withheld,
            "w_admitted_rel_diff": admitted_diff,
            "centralised_accuracy": acc["accuracy"],
            "centralised_macro_accuracy": macro_accuracy(acc["class_correct"],
                                                         acc["class_total"])}


def macro_accuracy(correct: dict, total: dict) -> float:
    return float(np.mean([correct[c] / total[c] for c in total])) if total else 0.0


def summary(sc: Scenario, out: DsiPlan, check: dict[str, Any], mcap: Path,
            fleet_seconds: float) -> dict[str, Any]:
    """results.json's `dsi` section: the check, per-message encodings and bytes, accuracy."""
    world = World(sc.world, seed=sc.seed)
    D, C = feature_dim(world, sc.dsi), num_classes(world, sc.dsi)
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
            "lam": sc.dsi.lam, "learner": sc.dsi.learner,
            "fleet_seconds": round(fleet_seconds, 2),
            **check, "fleet_accuracy": fleet_acc,
            "fleet_macro_accuracy": macro_accuracy(correct, total),
            "dense_bytes": wire.dense_nbytes(D, C), "naive_bytes": wire.naive_nbytes(D, C),
            "curve": curve, "sessions": out.sessions, "evals": out.evals,
            "late_joined_after_units": out.joined,
            "messages": stats_messages(mcap) if mcap.exists() else []}


def stats_messages(mcap: Path) -> list[dict[str, Any]]:
    """Every statistics message in the recording (a chunked one once, with its chunks):
    sender, its statistics seq, kind, samples, bytes as sent. A re-published message counts
    again (its bytes crossed again)."""
    rows: list[dict[str, Any]] = []
    current: dict[tuple[str, int], dict[str, Any]] = {}  # (sender, msg) -> its open row
    for r in iter_fleet(mcap):
        env = msgpack.unpackb(r.data, strict_map_key=False)
        if env[1] not in dsi.STATS_KINDS:
            continue
        body = env[8]
        payload = sum(len(v) for v in body.values() if isinstance(v, bytes))
        if env[1] in (dsi.STATS_DENSE, dsi.STATS_RAW):
            rows.append({"src": env[3], "dst": env[4], "seq": body["seq"], "kind": env[1],
                         "count": body["count"], "chunks": 1, "message_bytes": len(r.data),
                         "payload_bytes": payload})
            continue
        key = (env[3], body["msg"])
        if body["index"] == 0 or key not in current:  # a sender's chunks are logged in order
            current[key] = {"src": env[3], "dst": env[4], "seq": body["msg"], "kind": env[1],
                            "count": body["count"], "chunks": 0, "message_bytes": 0,
                            "payload_bytes": 0}
            rows.append(current[key])
        row = current[key]
        row["chunks"] += 1
        row["message_bytes"] += len(r.data)
        row["payload_bytes"] += payload
    return rows
