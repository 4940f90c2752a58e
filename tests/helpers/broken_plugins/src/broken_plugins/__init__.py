"""Plugins that fail on purpose: strategies that raise, answer too many rows or the wrong
shape inside the teacher or hang there, and an encounter policy that names a robot out of range."""

from __future__ import annotations

import time

import numpy as np

from agents.learning.ccl.base import ProgramRequest, PseudoSet, Strategy, TeacherState
from agents.learning.ccl.rr import RRStrategy


class Raises(Strategy):
    name = "raises"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        raise ZeroDivisionError("the plugin's own bug")


class TooMany(RRStrategy):
    """RR's answer, every row twice: 2n rows per class."""

    name = "too-many"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        ps = super().run(req, teacher)
        return ps.concat(ps)


class WrongShape(Strategy):
    name = "wrong-shape"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        return np.zeros((3, 3))  # type: ignore[return-value]


class Hangs(Strategy):
    """Never answers in time: the teacher's deadline must end the encounter, not this."""

    name = "hangs"

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        time.sleep(3600)
        raise AssertionError("unreachable within a test")


def wanders(me: str, traveller: str, known: frozenset[int], candidates: list) -> str | None:
    """An encounter policy that names a robot out of range."""
    return "r99" if candidates else None
