"""The ids of a CCL run's robots: `student0`, `teacher1` … (prefixed `j<j>-` in a sweep)."""

from __future__ import annotations


def robot_ids(teachers: int, prefix: str = "") -> list[str]:
    """The student and its teachers, in the order they are planned (model ids 0, 1, …)."""
    return [f"{prefix}student0"] + [f"{prefix}teacher{i}" for i in range(1, teachers + 1)]


def sweep_prefix(sweep: bool, j: int) -> str:
    """A single-condition run keeps the plain robot ids; a sweep prefixes them with `j<j>-`."""
    return f"j{j}-" if sweep else ""
