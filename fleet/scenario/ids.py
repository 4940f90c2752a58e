"""Names a scenario gives: robot ids (`student0`, `teacher1` …, `dsi0` …), its strategies."""

from __future__ import annotations


def robot_ids(teachers: int, prefix: str = "") -> list[str]:
    """The student and its teachers, in the order they are planned (model ids 0, 1, …)."""
    return [f"{prefix}student0"] + [f"{prefix}teacher{i}" for i in range(1, teachers + 1)]


def node_ids(k: int) -> list[str]:
    """A DSI run's nodes: dsi0, dsi1, ..."""
    return [f"dsi{i}" for i in range(k)]


AGGREGATOR = "aggregator"  # a star DSI run's aggregator


def sweep_prefix(sweep: bool, j: int) -> str:
    """A single-condition run keeps the plain robot ids; a sweep prefixes them with `j<j>-`."""
    return f"j{j}-" if sweep else ""


def known_strategy(name: str) -> str:
    """`name` if a query strategy of that name is registered, else ValueError listing them."""
    # Imported here, not at the top: the registry loads torch, which `fleet check` of a
    # scenario without strategies never needs (no circle: agents never imports fleet).
    from agents.learning.ccl.registry import REGISTRY

    if name not in REGISTRY:
        raise ValueError(f"unknown strategy {name!r}; known: {', '.join(sorted(REGISTRY))}")
    return name
