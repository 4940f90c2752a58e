"""Who is who in a living fleet: robot ids, sessions, start offsets and their configs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from agents.config import RobotConfig
from agents.peer_config import EncounterParams, PeerParams
from fleet.run.context import Group
from fleet.scenario.living import LivingConfig, robot_ids
from protocol.live import CLOCK_ROBOT

if TYPE_CHECKING:
    from fleet.run.context import PlanContext

# Training sessions in date order (the world's `training_dates`, paper Sec. V-A (2)); robot i
# drives session i mod 25, so a fleet of more than 25 robots shares sessions.
SESSIONS = 25


@dataclass(frozen=True)
class PlannedPeer:
    robot: str
    index: int
    session: str
    replica: int  # q-th robot on its session
    replicas: int


@dataclass
class LivingPlan:
    """Every robot of the fleet (those that join later too) and when what happens to whom."""

    peers: list[PlannedPeer]
    ticks: int
    configs: dict[str, RobotConfig] = field(default_factory=dict)
    joins: dict[str, float] = field(default_factory=dict)  # robot -> virtual time
    kills: dict[str, float] = field(default_factory=dict)
    outside: set[str] = field(default_factory=set)  # joiners someone else starts


def planned_peers(f: LivingConfig, training_dates: list[str]) -> list[PlannedPeer]:
    """Robot i drives training session i mod 25; robots sharing a session are spread over it."""
    ids = robot_ids(f.robots)
    dates = [training_dates[i % len(training_dates)] for i in range(f.robots)]
    count = {d: dates.count(d) for d in dates}
    seen: dict[str, int] = {}
    out = []
    for i, (rid, d) in enumerate(zip(ids, dates, strict=True)):
        q = seen.get(d, 0)
        seen[d] = q + 1
        out.append(PlannedPeer(rid, i, d, q, count[d]))
    return out


def peer_params(f: LivingConfig, p: PlannedPeer) -> dict:
    shared = {k: getattr(f, k) for k in EncounterParams.model_fields}
    return PeerParams(**shared, replica=p.replica,
                      replicas=p.replicas).model_dump(mode="json")


def plan_group(run: PlanContext) -> Group:
    """One group driven by the world clock: the robots that start at virtual time 0 (the
    joiners are started by the clock when their time comes)."""
    from bus_sim.world import World

    sc = run.sc
    f = sc.living
    dates = World(sc.world, seed=sc.seed).training_dates
    plan = LivingPlan(planned_peers(f, dates), f.ticks)
    for p in plan.peers:
        plan.configs[p.robot] = run.robot_config(p.robot, "peer", p.index, p.session,
                                                 params=peer_params(f, p))
    for e in f.events:
        (plan.joins if e.kind == "join" else plan.kills)[e.robot] = e.at_s
        if e.by == "outside":
            plan.outside.add(e.robot)
    first = [c for r, c in plan.configs.items() if r not in plan.joins]
    later = [c for r, c in plan.configs.items() if r in plan.joins]
    return Group(CLOCK_ROBOT, first, plan, later=later)
