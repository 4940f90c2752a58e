"""Typed message bodies, one constant per message kind, and the kind -> body registry."""

from __future__ import annotations

import math
from typing import Annotated, TypeVar

import msgspec
from msgspec import Meta

from protocol import keys

# --- kinds -----------------------------------------------------------------------------------
ERROR = "error"
ACK = "ack"
CLASSES_QUERY = "classes.query"
CLASSES_REPLY = "classes.reply"
EVALUATE = "control.evaluate"
ENCOUNTER = "control.encounter"
STAGE_REPORT = "control.stage_report"
SHUTDOWN = "control.shutdown"

# Error codes carried by an `error` body; a client can branch on them.
ERROR_CODES = (
    "too_large",  # payload over the receiver's size limit; refused before decoding
    "malformed",  # not a msgpack envelope
    "bad_version",  # envelope protocol version differs from ours
    "wrong_run",  # envelope run id is not the receiver's run
    "wrong_receiver",  # envelope addressed to another robot
    "unknown_kind",  # kind not in the registry
    "unexpected_kind",  # known kind, but not accepted on this endpoint
    "invalid_body",  # body does not match the kind's schema
    "rejected",  # well-formed request the robot refuses (e.g. unknown teacher)
    "forbidden",  # the sender may not use this endpoint (control is the supervisors')
    "internal",  # the handler failed; the robot's state is unchanged
    "unknown_program",  # a teacher has no query strategy of the requested name
    "program_failed",  # the strategy's program failed on the teacher (a plugin, named)
    "unavailable",  # no reply (peer gone) or timeout, raised locally by the caller
)
# A teacher's refusals of a program that end an encounter cleanly: the student keeps its model
# and reports the stage with the code as its outcome; the supervisor files it as a failure.
PROGRAM_REFUSALS = ("unknown_program", "program_failed")

MAX_CLASSES = 4096  # place classes of any message (the world has at most 50 x 50 = 2,500)
MAX_ID_LEN = 64


class Body(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of every message body: a msgpack map with exactly the declared fields.

    A message body declares no defaults: every field of its table in docs/protocol.md must
    be sent (a missing one is `invalid_body`, named). Only the nested parameter blocks whose
    defaults the docs list (`ProgramRequest`, `Link`) may omit fields.
    """


Count = Annotated[int, Meta(ge=0)]  # a number of messages, samples, bytes, queries
Text = Annotated[str, Meta(max_length=2000)]


class Error(Body):
    code: str
    detail: str

    def __post_init__(self) -> None:
        if self.code not in ERROR_CODES:
            raise ValueError(f"unknown error code {self.code!r}")
        if len(self.detail) > 2000:
            raise ValueError("error detail longer than 2000 characters")


class Ack(Body):
    pass


class ClassesQuery(Body):
    pass


class ClassesReply(Body):
    classes: list[int]
    num_classes: int

    def __post_init__(self) -> None:
        if not 0 < self.num_classes <= MAX_CLASSES:
            raise ValueError(f"num_classes {self.num_classes} out of range 1..{MAX_CLASSES}")
        if len(set(self.classes)) != len(self.classes):
            raise ValueError("classes contains duplicates")
        if any(not 0 <= c < self.num_classes for c in self.classes):
            raise ValueError("class id out of range")


def _check_robot(name: str, value: str) -> None:
    keys.check_id(value, name)  # a robot id must be usable in a key expression


class Link(Body):
    """A wireless link in virtual time (bus_sim.link.LinkSession); 0 bandwidth or window =
    unlimited.

    The one definition of a link: its fields and ranges (the `Meta` bounds, which also refuse
    NaN and infinity) are checked on decode, by `checked` for a link built in-process, and
    the scenario's [link] tables (fleet.scenario.LinkConfig) are generated from them.
    """

    bandwidth_bps: Annotated[float, Meta(ge=0, le=1e12, description="bit/s; 0 = unlimited")] = 0.0
    latency_s: Annotated[float, Meta(ge=0, le=60, description="per message, one way")] = 0.0
    loss: Annotated[float, Meta(ge=0, lt=1, description="probability a message is lost")] = 0.0
    window_s: Annotated[float, Meta(ge=0, le=1e6, description="time in range; 0 = unlimited")] = 0.0
    retries: Annotated[int, Meta(ge=0, le=100, description="re-sends of a lost exchange")] = 3
    backoff_s: Annotated[float, Meta(ge=0, le=60,
                                     description="wait before retry k: b * 2^(k-1)")] = 0.5
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1, description="seeds the loss draws")] = 0


B = TypeVar("B", bound=Body)


def checked(body: B) -> B:
    """`body` if it satisfies its schema's bounds (as a received one must), else ValueError.

    msgspec checks `Meta` bounds when it decodes; this applies the same check to a body built
    in-process.
    """
    return msgspec.convert(msgspec.to_builtins(body, builtin_types=(bytes,)), type(body))


class Encounter(Body):
    """Supervisor -> student: meet `teacher` now, learn from it, report the new accuracy."""

    teacher: str
    stage: int
    strategy: str
    n: int
    p_enc: str  # wire encoding of P(y|x): f32, f16 or topk (protocol.pseudo)
    x_dense: str  # wire encoding of dense x rows: f32 or f16
    p_k: int  # kept probabilities when p_enc = topk
    link: Link | None  # the encounter's simulated link; None = ideal
    budget_aware: bool  # fit N and the encoding to the link's window
    duplicate: bool  # fault: send every request twice

    def __post_init__(self) -> None:
        _check_robot("teacher", self.teacher)
        if self.p_enc not in ("f32", "f16", "topk") or self.x_dense not in ("f32", "f16"):
            raise ValueError("unknown pseudo-sample encoding")
        if not 1 <= self.p_k <= MAX_CLASSES:
            raise ValueError("p_k out of range")
        if not 1 <= self.stage <= 1000:
            raise ValueError("encounter stage out of range 1..1000")
        if not 1 <= self.n <= 10_000:
            raise ValueError("n (pseudo-samples per class) out of range 1..10000")
        if not self.strategy or len(self.strategy) > 32:
            raise ValueError("strategy name must be 1..32 characters")


class Evaluate(Body):
    """Supervisor -> student: (re)start from the stage-0 model for `strategy`, report it."""

    stage: int
    strategy: str  # "" = rr

    def __post_init__(self) -> None:
        if self.stage != 0:
            raise ValueError("evaluate is the stage-0 request")
        if len(self.strategy) > 32:
            raise ValueError("strategy name longer than 32 characters")


class StageReport(Body):
    stage: Annotated[int, Meta(ge=0, le=1000)]
    teacher: str  # "" for stage 0
    accuracy: float
    macro_accuracy: float
    retention: float  # top-1 on the test frames of the student's stage-0 classes (forgetting)
    pseudo_samples: Count  # received from the teacher this stage
    known_classes: list[Annotated[int, Meta(ge=0, lt=MAX_CLASSES)]]
    payload_bytes: Count  # pseudo-sample x and p bytes in the teacher's answer
    query_bytes: Count  # explicit query bytes the student sent (Prior)
    self_samples: Count  # I(M): pseudo-samples the student rebuilt from itself
    teacher_queries: Count  # black-box evaluations the teacher spent
    message_bytes: Count  # whole messages of the student-teacher exchange (both ways)
    outcome: Annotated[str, Meta(max_length=200)]  # ok, or what cut the encounter short
    n_used: Count  # pseudo-samples per class actually asked for (budget-aware)
    p_enc_used: Annotated[str, Meta(max_length=8)]
    link: dict[str, float | int | bool | None]  # the encounter's link report ({} = none)

    def __post_init__(self) -> None:
        for name in ("accuracy", "macro_accuracy", "retention"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a finite number in [0, 1]")
        if self.teacher:
            _check_robot("teacher", self.teacher)


def stage_report(stage: int, teacher: str, accuracy: float, macro_accuracy: float,
                 known_classes: list[int], **fields: object) -> StageReport:
    """A stage report with the fields an encounter did not reach at zero / ok / empty."""
    base: dict[str, object] = dict(pseudo_samples=0, payload_bytes=0, query_bytes=0,
                                   self_samples=0, teacher_queries=0, message_bytes=0,
                                   outcome="ok", n_used=0, p_enc_used="", link={},
                                   retention=0.0)
    return StageReport(stage=stage, teacher=teacher, accuracy=accuracy,
                       macro_accuracy=macro_accuracy, known_classes=known_classes,
                       **{**base, **fields})  # type: ignore[arg-type]


class Shutdown(Body):
    reason: Text


REGISTRY: dict[str, type[Body]] = {
    ERROR: Error,
    ACK: Ack,
    CLASSES_QUERY: ClassesQuery,
    CLASSES_REPLY: ClassesReply,
    EVALUATE: Evaluate,
    ENCOUNTER: Encounter,
    STAGE_REPORT: StageReport,
    SHUTDOWN: Shutdown,
}

KIND_OF: dict[type[Body], str] = {cls: kind for kind, cls in REGISTRY.items()}


def register(kind: str, cls: type[Body]) -> None:
    """Add a message kind (used by protocol extensions such as pseudo-samples and statistics)."""
    if kind in REGISTRY and REGISTRY[kind] is not cls:
        raise ValueError(f"message kind {kind!r} already registered")
    REGISTRY[kind] = cls
    KIND_OF[cls] = kind
