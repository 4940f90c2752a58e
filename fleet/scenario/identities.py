"""Every identity a hub admits: the robots any scenario can plan, the supervisor identities
that drive them, outsiders and other hubs (bus_sim.identity gives each its rights)."""

from __future__ import annotations

from bus_sim.identity import HUB, OUTSIDER, Role
from fleet.scenario.ids import AGGREGATOR, node_ids, robot_ids, sweep_prefix
from fleet.scenario.living import MAX_ROBOTS
from fleet.scenario.living import robot_ids as living_ids
from fleet.scenario.schema import MAX_DSI_NODES, MAX_SCENARIO_J, MAX_TEACHERS
from protocol import keys


def supervisor_ids() -> list[str]:
    """The supervisor, a sweep's driver of each scenario j, the living fleet's clock and the
    operator (protocol.keys.is_supervisor names them; fleet/modes/ccl/plan.py drives scenario j as
    `supervisor-j<j>`)."""
    ids = [keys.SUPERVISOR, keys.CLOCK_ROBOT, keys.OPERATOR]
    ids += [f"{keys.SUPERVISOR}-j{j}" for j in range(MAX_SCENARIO_J + 1)]
    assert all(keys.is_supervisor(i) for i in ids)
    return ids


def robot_identities() -> list[str]:
    """Every robot id a plan can hold (fleet/modes/*/plan.py name them with these functions):
    a CCL run's (plain, or prefixed per scenario j in a sweep), a DSI run's, a living fleet's
    (two digits up to 100 robots, as many as the largest id needs beyond)."""
    ids = set(robot_ids(MAX_TEACHERS))
    for j in range(MAX_SCENARIO_J + 1):
        ids.update(robot_ids(MAX_TEACHERS, sweep_prefix(True, j)))
    ids.update(node_ids(MAX_DSI_NODES))
    ids.add(AGGREGATOR)
    for n in sorted({100, MAX_ROBOTS}):
        ids.update(living_ids(n))
    return sorted(ids)


def hub_identities() -> dict[str, Role]:
    """Each identity the fleet's hubs admit, with its role."""
    out = {r: Role.ROBOT for r in robot_identities()}
    out.update({s: Role.SUPERVISOR for s in supervisor_ids()})
    out[OUTSIDER] = Role.OUTSIDER
    out[HUB] = Role.HUB
    return out
