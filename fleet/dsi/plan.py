"""Who is who in a DSI run: the nodes, the aggregator, which node observes which session."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from bus_sim.world import World
from fleet.run_types import SUPERVISOR, Group
from fleet.scenario import Scenario
from protocol import stats as wire
from protocol.envelope import DEFAULT_MAX_BYTES

if TYPE_CHECKING:
    from fleet.run import FleetRun

AGGREGATOR = "aggregator"
ENVELOPE_MARGIN = 4096  # envelope + msgpack framing around the array bytes (measured < 300 B)


def node_ids(k: int) -> list[str]:
    return [f"dsi{i}" for i in range(k)]


@dataclass
class DsiPlan:
    """Who gets which session, and what the fleet reported."""

    nodes: list[str]
    aggregator: str | None
    dates: list[str]  # the sessions driven, in date order
    assignment: dict[int, str]  # session index -> node id
    sessions: list[dict[str, Any]] = field(default_factory=list)  # per-session reports
    evals: dict[str, dict[str, Any]] = field(default_factory=dict)  # last evaluation per node
    models: dict[str, np.ndarray] = field(default_factory=dict)  # robot -> the W it served
    rounds: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # every evaluation


def plan_group(run: FleetRun) -> Group:
    """The aggregator (star topology) and the nodes; session i goes to node i mod K."""
    d = run.sc.dsi
    world = World(run.sc.world, seed=run.sc.seed)
    dates = list(world.training_dates)[: d.sessions]
    nodes = node_ids(d.nodes)
    assignment = {i: nodes[k] for i, k in d.assignment().items()}
    agg = AGGREGATOR if d.topology == "star" else None
    params = {"dsi": d.model_dump(mode="json"), "peers": nodes, "aggregator": agg}
    cfgs = []
    if agg is not None:
        cfgs.append(run.robot_config(agg, "aggregator", 0, "", params=params))
    for k, rid in enumerate(nodes):
        mine = ",".join(dates[i] for i, r in assignment.items() if r == rid)
        cfgs.append(run.robot_config(rid, "dsi", k + 1, mine, params=params))
    return Group(SUPERVISOR, cfgs, DsiPlan(nodes, agg, dates, assignment))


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
