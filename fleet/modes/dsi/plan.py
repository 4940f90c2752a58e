"""Who is who in a DSI run: the nodes, the aggregator, which node observes which unit."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.learning.analytic.fleet_data import feature_dim, num_classes
from bus_sim.world import World
from fleet.run.context import SUPERVISOR, Group
from fleet.scenario import Scenario
from fleet.scenario.ids import AGGREGATOR, node_ids
from protocol.envelope import DEFAULT_MAX_BYTES

if TYPE_CHECKING:
    from fleet.run.context import PlanContext

ENVELOPE_MARGIN = 4096  # envelope + msgpack framing around the array bytes (measured < 300 B)


@dataclass
class DsiPlan:
    """Who gets which unit of work, and what the fleet reported."""

    nodes: list[str]
    aggregator: str | None
    dates: list[str]  # the sessions driven, in date order
    assignment: dict[int, str]  # unit index -> node id
    shards: int = 1
    late: str | None = None  # the node that joins late, and after how many sessions
    late_after: int = 0
    sessions: list[dict[str, Any]] = field(default_factory=list)  # per-unit reports
    evals: dict[str, dict[str, Any]] = field(default_factory=dict)  # last evaluation per node
    models: dict[str, np.ndarray] = field(default_factory=dict)  # robot -> the W it served
    rounds: list[tuple[str, dict[str, Any]]] = field(default_factory=list)  # every evaluation
    last_seq: dict[str, int] = field(default_factory=dict)  # node -> newest statistics seq
    joined: dict[str, int] = field(default_factory=dict)  # late node -> units done before it
    kept: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # keep_models:
    # (units done, samples in W, the aggregator's W) at every evaluation

    @property
    def units(self) -> list[tuple[int, str, int]]:
        """(unit index, date, shard) in the order they are driven."""
        return [(u, self.dates[u // self.shards], u % self.shards)
                for u in range(len(self.dates) * self.shards)]


def plan_group(run: PlanContext) -> Group:
    """The aggregator (star topology) and the nodes; unit u goes to node u mod K (the late
    node, if any, is started by the driver once its time has come)."""
    d = run.sc.dsi
    world = World(run.sc.world, seed=run.sc.seed)
    dates = list(world.training_dates)[: d.sessions]
    nodes = node_ids(d.nodes)
    assignment = {u: nodes[k] for u, k in d.assignment().items()}
    agg = AGGREGATOR if d.topology == "star" else None
    params = {"dsi": d.model_dump(mode="json"), "peers": nodes, "aggregator": agg}
    cfgs = []
    if agg is not None:
        cfgs.append(run.robot_config(agg, "aggregator", 0, "", params=params))
    for k, rid in enumerate(nodes):
        mine = ",".join(dates[u // d.shards] for u, r in assignment.items() if r == rid)
        cfgs.append(run.robot_config(rid, "dsi", k + 1, mine, params=params))
    late = nodes[d.late_node] if d.late_node is not None else None
    plan = DsiPlan(nodes, agg, dates, assignment, d.shards, late, d.late_join_after)
    now = [c for c in cfgs if c.robot != late]
    return Group(SUPERVISOR, now, plan, later=[c for c in cfgs if c.robot == late])


def size_check(sc: Scenario) -> list[str]:
    """Every single message the plan sends must fit the receivers' limit (16 MiB); else why
    not. Statistics of any size travel (in 1 MiB chunks when larger); W is one reply."""
    d = sc.dsi
    world = World(sc.world, seed=sc.seed)
    D, C = feature_dim(world, d), num_classes(world, d)
    if 8 * D * C + ENVELOPE_MARGIN > DEFAULT_MAX_BYTES:
        return [f"W would be {8 * D * C} B > the receivers' {DEFAULT_MAX_BYTES} B limit; "
                "lower [world] descriptor_dim (or [dsi] buffer)"]
    return []
