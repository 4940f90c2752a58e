"""What a living fleet could have known: its floor, pooled ceiling and each robot's contact ceiling.

- floor: each robot's own model, trained on its own data, no communication (its accuracy
  when it started, the status of its first tick);
- pooled ceiling: one model of the same width trained on the union of every robot's data
  (with their labels): what the fleet would know if every robot had sent everything;
- contact ceiling of robot r: one model trained on r's data and that of every robot whose
  knowledge could have reached r through the exchanges that happened — directly or
  second-hand, in time order (a teacher passes on what it had learnt by the tick it
  answered).

The fleet's accuracy is reported as a fraction of each (`fractions`), with the peak-to-end
drop of its mean top-1. The ceilings are trained here, in the supervisor, after the run,
from the same world, seed and learning settings the robots had.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from agents.config import RobotConfig
from agents.learning.ccl.config import derive_seed, model_inputs
from agents.learning.ccl.experiment import model_data
from agents.learning.mlp import evaluate, train_supervised
from agents.peer_world import features, shared_world


def contacts(robots: Iterable[str], learned: Iterable[Mapping[str, Any]]) -> dict[str, set[str]]:
    """Robot -> the robots whose data could have reached it (itself included).

    `learned`: the exchanges that taught a student, with `student`, `teacher`, `asked_t` (the
    tick the teacher answered from) and `ended_t` (the tick the student distilled it). The
    teacher passes on what it held at `asked_t`: everything it distilled at or before it."""
    history: dict[str, list[tuple[int, frozenset[str]]]] = {
        r: [(-1, frozenset([r]))] for r in robots}

    def held(robot: str, t: int) -> frozenset[str]:
        return [s for at, s in history.setdefault(robot, [(-1, frozenset([robot]))])
                if at <= t][-1]

    for e in sorted(learned, key=lambda e: (e["ended_t"], e["student"], e["asked_t"])):
        s = e["student"]
        now = held(s, e["ended_t"]) | held(e["teacher"], e["asked_t"])
        history.setdefault(s, [(-1, frozenset([s]))]).append((e["ended_t"], now))
    return {r: set(h[-1][1]) for r, h in sorted(history.items())}


def references(configs: Mapping[str, RobotConfig], section: Mapping[str, Any]
               ) -> dict[str, Any]:
    """The `references` of a living fleet's results section (its robots' configs and the
    section's `robots`, `exchanges` and `timeline`)."""
    cfg0 = next(iter(configs.values()))
    world = shared_world(cfg0.world, cfg0.seed)
    exp = cfg0.learning.experiment_config()
    Xt, yt = features(world, world.test_date)
    test_X, test_y = model_inputs(Xt, exp), np.asarray(yt, np.int64)
    data: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for r, c in sorted(configs.items()):
        X, y = features(world, c.session)
        _, Xi, yi = model_data([(X, y)], 0, c.index, seed=c.seed, cfg=exp)
        data[r] = (Xi, yi)
    trained: dict[frozenset[str], tuple[float, float]] = {}

    def ceiling(members: Iterable[str]) -> tuple[float, float]:
        key = frozenset(members)
        if key not in trained:
            X = np.concatenate([data[r][0] for r in sorted(key)])
            y = np.concatenate([data[r][1] for r in sorted(key)])
            model = train_supervised(X, y, world.num_classes,
                                     seed=derive_seed(cfg0.seed, len(key), 0, "train"),
                                     config=exp.train)
            trained[key] = evaluate(model, test_X, test_y)
        return trained[key]

    took = [r["id"] for r in section.get("robots", []) if r["id"] in data]
    learned = [e for e in section.get("exchanges", []) if e["outcome"] == "learned"]
    reach = contacts(took, learned)
    pooled = ceiling(data)
    per_robot = []
    for r in section.get("robots", []):
        if r["id"] not in data:
            continue
        top1, macro = ceiling(reach[r["id"]])
        per_robot.append({"id": r["id"], "floor_top1": r["top1_start"], "top1_end": r["top1_end"],
                          "contacts": len(reach[r["id"]]), "contact_top1": top1,
                          "contact_macro": macro,
                          "of_contact": _ratio(r["top1_end"], top1)})
    # What pooling by brute force would cost: every robot's rows (f16, one column per class)
    # sent to every other robot.
    rows = sum(int(d[1].size) for d in data.values())
    raw = rows * world.num_classes * 2 * (len(data) - 1)
    floor = _mean([p["floor_top1"] for p in per_robot])
    end = _mean([p["top1_end"] for p in per_robot])
    contact = _mean([p["contact_top1"] for p in per_robot])
    series = [t["top1_mean"] for t in section.get("timeline", [])]
    peak = max(series) if series else None
    return {
        "floor_top1": floor, "pooled_top1": pooled[0], "pooled_macro": pooled[1],
        "contact_top1_mean": contact, "end_top1": end,
        "fractions": {"of_floor": _ratio(end, floor), "of_pooled": _ratio(end, pooled[0]),
                      "of_contact": _mean([p["of_contact"] for p in per_robot])},
        "raw_rows_bytes": raw, "peak_top1": peak, "peak_to_end_drop": (round(peak - series[-1], 4)
                                                if series and peak is not None else None),
        "robots": per_robot,
        "how": "floor: each robot's first model; pooled: one model (same width) on every "
               "robot's data; contact: one per robot on the data that could have reached it "
               "through the exchanges that taught it (docs/fleet.md, 'References')"}


def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return round(float(np.mean(xs)), 4) if xs else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 4) if a is not None and b else None
