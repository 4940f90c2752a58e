"""The teacher's query endpoints, both sides: the bodies a student sends, the teacher's handlers."""

from __future__ import annotations

import itertools
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TypeVar

from agents.learning.ccl.base import TeacherState
from agents.learning.ccl.encounter import LocalTeacher
from agents.learning.ccl.registry import STRATEGIES, ProgramFailed
from agents.learning.ccl.wire import WireEncoding
from agents.plugins import UnknownPlugin
from bus_sim.bus import Bus
from protocol import keys
from protocol import messages as m
from protocol.ccl import (
    CPM_QUERY,
    CPM_REPLY,
    PROGRAM_QUERY,
    PSEUDO_REPLY,
    CpmQuery,
    CpmReply,
    ProgramQuery,
    ProgramRequest,
    PseudoReply,
)
from protocol.envelope import Envelope, ProtocolError
from protocol.pseudo import QueryBlock
from protocol.status import StrategyInfo

B = TypeVar("B", bound=m.Body)

# A plugin program's deadline on the teacher, as a share of timeouts.query_s: the student's
# wait for the whole answer, so past the deadline the typed error still reaches it in time.
PROGRAM_SHARE = 0.5
MAX_STUCK = 4  # plugin programs left running past their deadline before plugins are refused
_RUNS = itertools.count(1)


def program_query(request: ProgramRequest, enc: WireEncoding) -> ProgramQuery:
    """The body of a program query: the declarative request and the answer's wire encoding."""
    return ProgramQuery(request=request, x_dense=enc.x_dense, p_enc=enc.p, p_k=enc.p_k)


def cpm_query(queries: QueryBlock, enc: WireEncoding) -> CpmQuery:
    """The body of an explicit (Prior) query: the student's rows and the CPMs' encoding."""
    return CpmQuery(queries=queries, p_enc=enc.p, p_k=enc.p_k)


class WirePort(ABC):
    """The encounter's TeacherPort (agents.learning.ccl.encounter) as requests on a teacher's
    endpoints: program and cpm build their bodies here and hand them to `_send`, which a
    transport implements (over the bus, or a living-fleet peer's two passes)."""

    @abstractmethod
    def classes(self) -> m.ClassesReply: ...

    @abstractmethod
    def _send(self, endpoint: str, body: m.Body, kind: str, cls: type[B]) -> B:
        """The teacher's answer of kind `kind` (a `cls`) to `body` on its `endpoint`."""

    def program(self, request: ProgramRequest, enc: WireEncoding) -> PseudoReply:
        return self._send(keys.PROGRAM, program_query(request, enc), PSEUDO_REPLY, PseudoReply)

    def cpm(self, queries: QueryBlock, enc: WireEncoding) -> CpmReply:
        return self._send(keys.CPM, cpm_query(queries, enc), CPM_REPLY, CpmReply)


def answer_program(teacher: TeacherState, body: ProgramQuery) -> PseudoReply:
    """Teacher side of a program query (ValueError / TypeError: refused): the declared program
    run on the black box; a student-side strategy (Prior) has no program to run. Of the
    refusals, UnknownPlugin says this teacher has no such strategy and ProgramFailed that a
    plugin's program failed (raised, or answered rows it may not send, which the answer's
    wire encoding may refuse too)."""
    enc = WireEncoding(x_dense=body.x_dense, p=body.p_enc, p_k=body.p_k)
    plugin = STRATEGIES.info(body.request.strategy)
    if plugin.obj.student_side:
        raise ValueError(f"{plugin.name!r} is student-side: send cpm queries")
    try:
        return LocalTeacher(teacher).program(body.request, enc)
    except ProgramFailed:
        raise
    except (TypeError, ValueError) as e:
        if plugin.builtin:
            raise
        raise ProgramFailed(f"strategy {plugin.label()}: its answer cannot be sent: {e}") \
            from None


def advertised() -> list[StrategyInfo]:
    """Every strategy this process can answer, built-in and installed (a status reply's)."""
    return [StrategyInfo(name=p.name, version=p.version) for p in STRATEGIES.plugins().values()]


class PluginRunner:
    """Runs a plugin strategy's program with a deadline: on a daemon thread of its own, waited
    for at most `deadline_s`; past it, ProgramFailed (answered `program_failed`, "timed out")
    and the teacher serves on. Python cannot stop a thread: a program that never returns keeps
    its thread (and what it computes, on a core) until the process ends, so at most
    `max_stuck` may be left behind; while that many are, the plugins' programs are refused
    without being started (the built-ins still run)."""

    def __init__(self, deadline_s: float, max_stuck: int = MAX_STUCK) -> None:
        if not deadline_s > 0:
            raise ValueError(f"deadline_s must be > 0, got {deadline_s!r}")
        self.deadline_s, self.max_stuck = deadline_s, max_stuck
        self._lock = threading.Lock()
        self.stuck: set[str] = set()  # names of the threads still running past their deadline

    def run(self, label: str, program: Callable[[], PseudoReply]) -> PseudoReply:
        with self._lock:
            if len(self.stuck) >= self.max_stuck:
                raise ProgramFailed(f"strategy {label} not started: {len(self.stuck)} plugin "
                                    "programs of this teacher are still running past their "
                                    f"deadline of {self.deadline_s:g} s")
        out: dict[str, object] = {}
        done = threading.Event()

        def work() -> None:
            try:
                out["reply"] = program()
            except BaseException as e:  # noqa: BLE001 - handed to the waiting handler
                out["error"] = e
            finally:
                with self._lock:
                    done.set()
                    self.stuck.discard(threading.current_thread().name)

        worker = threading.Thread(target=work, name=f"program-{next(_RUNS)}-{label}"[:60],
                                  daemon=True)
        worker.start()
        if not done.wait(self.deadline_s):
            with self._lock:
                if not done.is_set():
                    self.stuck.add(worker.name)
                    raise ProgramFailed(f"strategy {label} timed out: no answer within "
                                        f"{self.deadline_s:g} s (its thread runs on)")
        if "error" in out:
            raise out["error"]  # type: ignore[misc]
        return out["reply"]  # type: ignore[return-value]


def answer_cpm(teacher: TeacherState, body: CpmQuery) -> CpmReply:
    """Teacher side of an explicit query (ValueError: the queries are unusable)."""
    return LocalTeacher(teacher).cpm(body.queries, WireEncoding(p=body.p_enc, p_k=body.p_k))


class TeacherEndpoints:
    """The classes, cpm and program endpoints of a robot that teaches, answered from the black
    box `state()` returns at each query (the teacher robot's fixed one, a peer's current one).

    `before_program` runs on each program query before it is answered (the teacher's injected
    faults).
    """

    def __init__(self, state: Callable[[], TeacherState], *,
                 before_program: Callable[[Envelope], None] | None = None,
                 deadline_s: float | None = None) -> None:
        self.state = state
        self.before_program = before_program
        # A plugin's program runs on a thread of its own for at most this long (None: on the
        # handler's thread, unbounded; the built-ins always run there).
        self.plugins = PluginRunner(deadline_s) if deadline_s is not None else None

    def serve(self, bus: Bus, *, inline: bool) -> None:
        """Register the three endpoints; `inline` (Bus.serve) only if the robot's own code
        never waits on them: their handlers never query anyone themselves."""
        bus.serve(keys.CLASSES, self.classes, {m.CLASSES_QUERY}, inline=inline)
        bus.serve(keys.CPM, self.cpm, {CPM_QUERY}, inline=inline)
        bus.serve(keys.PROGRAM, self.program, {PROGRAM_QUERY}, inline=inline)

    def classes(self, env: Envelope, body: m.Body) -> m.Body:
        return LocalTeacher(self.state()).classes()

    def cpm(self, env: Envelope, body: m.Body) -> m.Body:
        if not isinstance(body, CpmQuery):  # the bus accepts only cpm.query here
            raise ProtocolError("unexpected_kind", f"cpm endpoint got {type(body).__name__}")
        try:
            return answer_cpm(self.state(), body)
        except ValueError as e:
            raise ProtocolError("invalid_body", f"queries: {e}") from None

    def program(self, env: Envelope, body: m.Body) -> m.Body:
        if not isinstance(body, ProgramQuery):  # the bus accepts only program.query here
            raise ProtocolError("unexpected_kind", f"program endpoint got {type(body).__name__}")
        if self.before_program is not None:
            self.before_program(env)
        try:
            state = self.state()
            plugin = STRATEGIES.info(body.request.strategy)
            if plugin.builtin or self.plugins is None:
                return answer_program(state, body)
            return self.plugins.run(plugin.label(), lambda: answer_program(state, body))
        except UnknownPlugin as e:  # a teacher answers only the programs it has
            raise ProtocolError("unknown_program", str(e)) from None
        except ProgramFailed as e:  # contained: this teacher stays up and keeps serving
            raise ProtocolError("program_failed", str(e)) from None
        except (TypeError, ValueError) as e:
            raise ProtocolError("rejected", f"program request: {e}") from None
