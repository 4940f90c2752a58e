"""A teacher robot reached over the bus, behind the encounter's teacher port."""

from __future__ import annotations

from typing import TypeVar

from agents.learning.ccl.wire import WireEncoding
from bus_sim.bus import Bus
from bus_sim.link import LinkSession
from protocol import keys
from protocol import messages as m
from protocol.ccl import (
    CPM_REPLY,
    PSEUDO_REPLY,
    CpmQuery,
    CpmReply,
    ProgramQuery,
    ProgramRequest,
    PseudoReply,
)
from protocol.envelope import ProtocolError
from protocol.pseudo import QueryBlock

B = TypeVar("B", bound=m.Body)


class BusTeacher:
    """agents.learning.ccl.encounter.TeacherPort over `bus`: every call is one request to the
    teacher's endpoint, across the encounter's simulated `link` (None = ideal); `duplicate`
    (a fault) sends each request twice."""

    def __init__(self, bus: Bus, teacher: str, *, timeout: float,
                 link: LinkSession | None = None, duplicate: bool = False) -> None:
        self.bus, self.teacher = bus, teacher
        self._ask = {"timeout": timeout, "link": link, "duplicate": duplicate}

    def _request(self, endpoint: str, body: m.Body, kind: str, cls: type[B]) -> B:
        _, reply = self.bus.request(self.teacher, endpoint, body, accept={kind}, **self._ask)
        if not isinstance(reply, cls):  # the registry maps `kind` to `cls`: cannot happen
            raise ProtocolError("unexpected_kind", f"{self.teacher} answered "
                                f"{type(reply).__name__}, expected {cls.__name__}")
        return reply

    def classes(self) -> m.ClassesReply:
        return self._request(keys.CLASSES, m.ClassesQuery(), m.CLASSES_REPLY, m.ClassesReply)

    def program(self, request: ProgramRequest, enc: WireEncoding) -> PseudoReply:
        body = ProgramQuery(request=request, x_dense=enc.x_dense, p_enc=enc.p, p_k=enc.p_k)
        return self._request(keys.PROGRAM, body, PSEUDO_REPLY, PseudoReply)

    def cpm(self, queries: QueryBlock, enc: WireEncoding) -> CpmReply:
        body = CpmQuery(queries=queries, p_enc=enc.p, p_k=enc.p_k)
        return self._request(keys.CPM, body, CPM_REPLY, CpmReply)
