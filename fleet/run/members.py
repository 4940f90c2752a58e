"""Who belongs to a run: its planned robots and the supervisor identities that drive them.

Robots keep requests from anyone else out of the run's books (bus_sim.bus, "kept apart"), so
every robot of a run gets the same list, computed from the plan alone.
"""

from __future__ import annotations

from collections.abc import Iterable

from fleet.run.context import Group


def members(groups: Iterable[Group]) -> list[str]:
    """Every robot id and every driver id of the plan, sorted (robots started later, such as a
    late-joining DSI node, included)."""
    groups = list(groups)
    return sorted({g.driver_id for g in groups}
                  | {c.robot for g in groups for c in [*g.robots, *g.later]})


def assign_members(groups: list[Group]) -> None:
    """Write the run's member list into every robot config of the plan."""
    ids = members(groups)
    for g in groups:
        for c in [*g.robots, *g.later]:
            c.members = list(ids)
