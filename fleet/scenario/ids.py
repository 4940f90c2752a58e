"""Names a scenario gives: robot ids (`student0`, `teacher1` …, `dsi0` …), its strategies and
learners (built-in or installed plugins, agents.plugins)."""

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


def known_strategy(name: str, context: object = None) -> str:
    """`name` if a query strategy of that name is built in or installed as a plugin, else
    ValueError listing both (agents.plugins). With a validation context holding a set
    `lacking` (a robot that only serves, `fleet robot`), a name not installed here is noted
    there instead: that robot refuses it when asked (`unknown_program`)."""
    # Imported here, not at the top: the registry loads torch, which `fleet check` of a
    # scenario without strategies never needs (no circle: agents never imports fleet).
    from agents.learning.ccl.registry import STRATEGIES

    if not STRATEGIES.has(name):
        lacking = context.get("lacking") if isinstance(context, dict) else None
        if not isinstance(lacking, set):
            raise ValueError(STRATEGIES.unknown(name))
        lacking.add(name)
    return name


def known_learner(name: str) -> str:
    """`name` if a DSI learner of that name is built in or installed, else ValueError."""
    # Imported here, as the strategies are: the learners load scipy, which `fleet check` of a
    # scenario otherwise never needs.
    from agents.learning.analytic.dsi_learner import LEARNERS

    if not LEARNERS.has(name):
        raise ValueError(LEARNERS.unknown(name))
    return name
