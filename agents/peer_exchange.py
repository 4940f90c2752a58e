"""One knowledge transfer of a living-fleet robot: the CCL encounter, split at the wire.

A peer cannot wait for its teacher's answer (the teacher may be asking it at the same time),
so the one CCL encounter, `agents.learning.ccl.encounter.meet`, runs in two passes against
two teacher ports: `plan_exchange` runs it until it asks the teacher (the request is captured,
nothing is trained) and the robot sends that request asynchronously; `finish_exchange` runs
it again, later, with the answer that arrived — same classes, same fitted N and encoding,
same seeds, so the second pass builds exactly the request the first one sent, checks it,
and distils (M_s = L-bar(I(M) U I*(teacher)), paper Sec. III). The teacher side answers from
its own current model (`teacher_view`), as the teacher robot does.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from agents import teacher_endpoints
from agents.learning.ccl.base import TeacherState
from agents.learning.ccl.config import ExperimentConfig, derive_seed
from agents.learning.ccl.encounter import (
    BadAnswer,
    EncounterResult,
    EncounterSpec,
    FitBudget,
    meet,
)
from agents.learning.ccl.experiment import BUFFER_STRATEGIES, model_data
from agents.learning.ccl.memory import ClassMemory, MemoryRule
from agents.learning.ccl.pipeline import StudentState
from agents.learning.ccl.wire import WireEncoding
from agents.learning.mlp import train_supervised
from agents.teacher_endpoints import B, WirePort
from protocol.ccl import CpmQuery, CpmReply, ProgramQuery, PseudoReply
from protocol.messages import Body, ClassesReply


def own_student(X: np.ndarray, y: np.ndarray, num_classes: int, *, seed: int, index: int,
                cfg: ExperimentConfig, strategy: str,
                memory: MemoryRule | None = None) -> StudentState:
    """Robot `index` knows K random classes of its own session (all their frames there),
    drawn and trained from (seed, index) alone; it keeps its samples for oracle strategies.
    With a memory rule it keeps what it learns in a ClassMemory (its own rows first), and
    an oracle's buffer is the memory's real rows."""
    classes, Xi, yi = model_data([(X, y)], 0, index, seed=seed, cfg=cfg)
    model = train_supervised(Xi, yi, num_classes, seed=derive_seed(seed, index, 0, "train"),
                             config=cfg.train)
    keep = strategy in BUFFER_STRATEGIES
    if memory is None:
        return StudentState(model, classes, num_classes, Xi if keep else None,
                            yi if keep else None)
    mem = ClassMemory.first_hand(Xi, yi, num_classes, memory,
                                 seed=derive_seed(seed, index, 0, "classes"))
    if not keep:
        return StudentState(model, classes, num_classes, memory=mem)
    bx, by, own = mem.real_rows()
    return StudentState(model, classes, num_classes, bx, by, own_rows=own, memory=mem)


def teacher_view(s: StudentState) -> TeacherState:
    """What a peer shows as a teacher: its current black box, the classes it knows now, and
    (oracle strategies only) the real samples it holds."""
    return TeacherState(s.model, s.known, s.num_classes, s.buffer_X, s.buffer_y,
                        replay_first_hand=s.own_rows)  # received rows answer with their label


def answer_program(s: StudentState, body: ProgramQuery) -> PseudoReply:
    """What a peer's program endpoint answers from its model `s` (ValueError: refused)."""
    return teacher_endpoints.answer_program(teacher_view(s), body)


def answer_cpm(s: StudentState, body: CpmQuery) -> CpmReply:
    """What a peer's cpm endpoint answers from its model `s` (ValueError: unusable queries)."""
    return teacher_endpoints.answer_cpm(teacher_view(s), body)


@dataclass(frozen=True)
class Request:
    """What the first pass asked the teacher: endpoint, body, the kind of its answer, and
    what a budget-aware fit chose (None: no fit)."""

    endpoint: str
    body: Body
    answer_kind: str
    fitted: tuple[int, str] | None


class _Captured(Exception):
    def __init__(self, endpoint: str, body: Body, answer_kind: str) -> None:
        super().__init__(endpoint)
        self.endpoint, self.body, self.answer_kind = endpoint, body, answer_kind


class _CapturePort(WirePort):
    """First pass: the teacher's classes (from its published pose); the request is caught."""

    def __init__(self, classes: ClassesReply) -> None:
        self._classes = classes

    def classes(self) -> ClassesReply:
        return self._classes

    def _send(self, endpoint: str, body: Body, kind: str, cls: type[B]) -> B:
        raise _Captured(endpoint, body, kind)


class _AnswerPort(_CapturePort):
    """Second pass: the answer that arrived, for exactly the request that was sent."""

    def __init__(self, classes: ClassesReply, sent: Request, answer: Body) -> None:
        super().__init__(classes)
        self.sent, self.answer = sent, answer

    def _send(self, endpoint: str, body: Body, kind: str, cls: type[B]) -> B:
        if msgspec.msgpack.encode(body) != msgspec.msgpack.encode(self.sent.body):
            raise BadAnswer("the encounter's second pass asked another request than was sent")
        if not isinstance(self.answer, cls):
            raise BadAnswer(f"answer is {type(self.answer).__name__}, expected {cls.__name__}")
        return self.answer


def plan_exchange(student: StudentState, classes: ClassesReply, spec: EncounterSpec,
                  cfg: ExperimentConfig, fit: FitBudget | None = None) -> Request:
    """First pass of `meet`: the request to send (nothing is trained)."""
    chosen: list[tuple[int, str]] = []

    def recording_fit(n: int, p_enc: str, teacher_classes: int) -> tuple[int, str]:
        assert fit is not None
        chosen.append(fit(n, p_enc, teacher_classes))
        return chosen[-1]

    try:
        meet(student, _CapturePort(classes), spec, cfg,
             fit=recording_fit if fit is not None else None)
    except _Captured as c:
        return Request(c.endpoint, c.body, c.answer_kind, chosen[-1] if chosen else None)
    raise RuntimeError("the encounter asked the teacher nothing")


def finish_exchange(student: StudentState, classes: ClassesReply, sent: Request, answer: Body,
                    spec: EncounterSpec, cfg: ExperimentConfig,
                    teacher_hops: dict[int, int] | None = None) -> EncounterResult:
    """Second pass of `meet` with the teacher's answer: the distilled student (BadAnswer or
    TeacherMismatch, both ValueError, if the answer cannot be used). `teacher_hops`: how
    the teacher's pose said it knows each class."""
    fitted = sent.fitted
    fit = (lambda n, p, k: fitted) if fitted is not None else None
    return meet(student, _AnswerPort(classes, sent, answer), spec, cfg, fit=fit,
                teacher_hops=teacher_hops)


def warm_up(X: np.ndarray, y: np.ndarray, num_classes: int, strategy: str) -> None:
    """One tiny exchange end to end (train, plan, answer, distil, evaluate), so that a zygote
    has initialised torch's and the strategies' lazy state before it forks its robots: they
    then share those pages instead of each building its own copy."""
    from agents.learning.ccl.config import model_inputs
    from agents.learning.mlp import TrainConfig, evaluate

    cfg = ExperimentConfig(train=TrainConfig(hidden=8, steps=2, min_epochs=1, max_epochs=1),
                           distill_steps=2)
    a = own_student(X, y, num_classes, seed=0, index=0, cfg=cfg, strategy=strategy)
    b = own_student(X, y, num_classes, seed=0, index=1, cfg=cfg, strategy=strategy)
    spec = EncounterSpec(strategy, 1, WireEncoding(), seed=0, scenario=0, stage=1)
    classes = ClassesReply(classes=b.known.tolist(), num_classes=num_classes)
    sent = plan_exchange(a, classes, spec, cfg)
    answer = (answer_program(b, sent.body) if isinstance(sent.body, ProgramQuery)
              else answer_cpm(b, sent.body))  # type: ignore[arg-type]
    res = finish_exchange(a, classes, sent, answer, spec, cfg)
    evaluate(res.student.model, model_inputs(X[:64], cfg), y[:64])
