"""One CCL encounter, written once: classes -> program -> pseudo-set -> distil (paper Sec. III).

M_s = L-bar( I(M_{s-1}) U I*(T_s) ). The student side runs against a `TeacherPort`: the
in-process engine (`LocalTeacher`, a TeacherState behind the port) and the student robot (a
teacher robot over the bus, agents.bus_teacher.BusTeacher) implement it, so the engine and the
fleet run the same code and give the same numbers. Every random choice is seeded by
(seed, scenario, stage, role) only (`derive_seed`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from msgspec.structs import replace

from protocol.ccl import CpmReply, ProgramRequest, PseudoReply
from protocol.messages import ClassesReply
from protocol.pseudo import QueryBlock

from .base import TeacherState
from .config import ExperimentConfig, derive_seed
from .pipeline import (
    StudentState,
    ccl_stage,
    make_request,
    prior_queries,
    prior_receive,
    student_receive,
    teacher_answer,
    teacher_serve,
)
from .registry import PRIOR_FAMILY, get_strategy
from .wire import WireEncoding, wire_bytes


class TeacherPort(Protocol):
    """What a student can ask a teacher: its classes, a query program, explicit queries."""

    def classes(self) -> ClassesReply: ...

    def program(self, request: ProgramRequest, enc: WireEncoding) -> PseudoReply: ...

    def cpm(self, queries: QueryBlock, enc: WireEncoding) -> CpmReply: ...


class LocalTeacher:
    """A teacher's black box (and, for the declared oracles, its replay buffer) behind the
    port, in-process: the engine calls it directly, the teacher robot from its handlers."""

    def __init__(self, state: TeacherState) -> None:
        self.state = state

    def classes(self) -> ClassesReply:
        return ClassesReply(classes=self.state.classes.tolist(),
                            num_classes=self.state.num_classes)

    def program(self, request: ProgramRequest, enc: WireEncoding) -> PseudoReply:
        return teacher_serve(self.state, request, enc)

    def cpm(self, queries: QueryBlock, enc: WireEncoding) -> CpmReply:
        return teacher_answer(self.state, queries, enc)


class TeacherMismatch(ValueError):
    """The teacher's class space is not the student's: nothing can be learnt from it."""


class BadAnswer(ValueError):
    """The teacher's answer failed validation: the student learns nothing from it."""


@dataclass(frozen=True)
class EncounterSpec:
    """What the student asks for: strategy, N per class, the wire encoding, and the
    (seed, scenario, stage) its random choices derive from."""

    strategy: str
    n: int
    enc: WireEncoding
    seed: int
    scenario: int
    stage: int

    def seed_of(self, role: str) -> int:
        return derive_seed(self.seed, self.scenario, self.stage, role)


@dataclass(frozen=True)
class EncounterResult:
    student: StudentState  # the distilled student M_s
    pseudo_samples: int  # I*(teacher): pseudo-samples received
    payload_bytes: int  # their x and p bytes
    query_bytes: int  # explicit query bytes sent (Prior)
    self_samples: int  # I(M): pseudo-samples the student rebuilt from itself
    teacher_queries: int  # black-box evaluations the teacher spent


# A budget-aware student's choice: (N, P encoding, teacher's class count) -> (N, P encoding).
FitBudget = Callable[[int, str, int], tuple[int, str]]


def meet(student: StudentState, teacher: TeacherPort, spec: EncounterSpec,
         cfg: ExperimentConfig, *, fit: FitBudget | None = None,
         teacher_hops: Mapping[int, int] | None = None) -> EncounterResult:
    """The student meets one teacher: ask its classes, query it, distil -> the new student.

    Prior (an oracle) sends the student's own samples as explicit queries — instead of any
    generated query (`prior`) or next to the teacher's RR / Entropy pseudo-samples
    (`prior-rr`, `prior-entropy`, the paper's "additional samples") — and is distilled as
    Replay on the student's side; every other strategy is a declarative program the
    teacher runs. `fit` lets a budget-aware student shrink N and the encoding once it knows
    the teacher's classes; `teacher_hops` is how the teacher said it knows each class (a
    living robot's provenance, read by a student with a memory). Raises TeacherMismatch or
    BadAnswer (both ValueError) when the teacher's answers cannot be used; transport errors
    pass through.
    """
    cls = teacher.classes()
    if cls.num_classes != student.num_classes:
        raise TeacherMismatch(f"the teacher has {cls.num_classes} classes, the student "
                              f"{student.num_classes}")
    n, enc = spec.n, spec.enc
    if fit is not None:
        n, p_enc = fit(n, enc.p, len(cls.classes))
        enc = WireEncoding(x_dense=enc.x_dense, p=p_enc, p_k=enc.p_k)
    strategy = get_strategy(spec.strategy)
    prior = spec.strategy in PRIOR_FAMILY
    generated = getattr(strategy, "base", "") if prior else spec.strategy  # "" = no program
    # Prior's own program request only parameterises the student's self-inversion (Replay).
    req = make_request(generated or "rr", n, student,
                       seed=spec.seed_of("program"), k=cfg.rr_k, oversample=cfg.oversample,
                       r=cfg.r, base=cfg.base, mix=cfg.mix)
    sent = qbytes = queries = 0
    pseudo, tc = None, None
    if generated:  # a declarative program the teacher runs (prior-rr/-entropy: its base part)
        reply = teacher.program(req, enc)
        try:
            pseudo, tc = student_receive(reply)
        except ValueError as e:
            raise BadAnswer(str(e)) from None
        sent, queries = wire_bytes(reply.pseudo), int(reply.queries)
    if prior:  # oracle: our own samples are the queries (instead of, or next to, the program)
        X, block = prior_queries(student, n, enc=enc, seed=spec.seed_of("queries"))
        answer = teacher.cpm(block, enc)
        try:
            own, tc_own = prior_receive(X, answer, student.num_classes)
        except ValueError as e:
            raise BadAnswer(str(e)) from None
        if tc is not None and not np.array_equal(np.sort(tc), np.sort(tc_own)):
            raise BadAnswer("the teacher's classes differ between its two answers")
        pseudo = own if pseudo is None else pseudo.concat(own)
        tc = tc_own
        sent, qbytes, queries = sent + len(answer.cpms.p), len(block.x), queries + own.n
        req = replace(req, strategy=spec.strategy)
    res = ccl_stage(student, pseudo, tc, strategy_req=req, seed=spec.seed_of("distill"),
                    config=cfg.distill_train, teacher_hops=teacher_hops)
    return EncounterResult(res.student, pseudo.n, sent, qbytes, res.self_pseudo.n, queries)
