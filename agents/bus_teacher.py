"""A teacher robot reached over the bus, behind the encounter's teacher port."""

from __future__ import annotations

from agents.teacher_endpoints import B, WirePort
from bus_sim.bus import Bus
from bus_sim.link import LinkSession
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError


class BusTeacher(WirePort):
    """agents.learning.ccl.encounter.TeacherPort over `bus`: every call is one request to the
    teacher's endpoint, across the encounter's simulated `link` (None = ideal); `duplicate`
    (a fault) sends each request twice."""

    def __init__(self, bus: Bus, teacher: str, *, timeout: float,
                 link: LinkSession | None = None, duplicate: bool = False) -> None:
        self.bus, self.teacher = bus, teacher
        self._ask = {"timeout": timeout, "link": link, "duplicate": duplicate}

    def _send(self, endpoint: str, body: m.Body, kind: str, cls: type[B]) -> B:
        _, reply = self.bus.request(self.teacher, endpoint, body, accept={kind}, **self._ask)
        if not isinstance(reply, cls):  # the registry maps `kind` to `cls`: cannot happen
            raise ProtocolError("unexpected_kind", f"{self.teacher} answered "
                                f"{type(reply).__name__}, expected {cls.__name__}")
        return reply

    def classes(self) -> m.ClassesReply:
        return self._send(keys.CLASSES, m.ClassesQuery(), m.CLASSES_REPLY, m.ClassesReply)
