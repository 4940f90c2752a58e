"""CCL message bodies: declarative query programs, explicit queries, and pseudo-sample answers.

The nested blocks are the layouts of `protocol.pseudo` (encode_pseudo, encode_queries,
encode_cpms); their byte strings are validated in full by the matching decoders.
"""

from __future__ import annotations

from typing import Any

import msgspec

from protocol import pseudo
from protocol.messages import MAX_CLASSES, Body, register

PROGRAM_QUERY = "program.query"
PSEUDO_REPLY = "program.pseudo"
CPM_QUERY = "cpm.query"
CPM_REPLY = "cpm.reply"


def _check_encodings(x_dense: str, p_enc: str, p_k: int) -> None:
    if x_dense not in ("f16", "f32"):
        raise ValueError(f"x_dense must be f16 or f32, got {x_dense!r}")
    if p_enc not in pseudo.P_ENCODINGS:
        raise ValueError(f"p_enc must be one of {pseudo.P_ENCODINGS}, got {p_enc!r}")
    if not 1 <= p_k <= MAX_CLASSES:
        raise ValueError("p_k out of range")


class PseudoBlock(Body):
    """n pseudo-samples: x rows then P rows (protocol.pseudo.encode_pseudo)."""

    n: int
    C: int
    k: int
    x_enc: str
    p_enc: str
    p_k: int
    x: bytes
    p: bytes


class PseudoWire(Body):
    """A pseudo-set: k-hot rows and dense rows, grouped by class with per-class counts."""

    C: int
    khot: PseudoBlock
    dense: PseudoBlock
    khot_counts: list[int]
    dense_counts: list[int]


class QueryBlock(Body):
    """n explicit queries x (protocol.pseudo.encode_queries)."""

    n: int
    C: int
    k: int
    x_enc: str
    x: bytes


class CpmBlock(Body):
    """n class probability maps (protocol.pseudo.encode_cpms)."""

    n: int
    C: int
    p_enc: str
    p_k: int
    p: bytes


class ProgramQuery(Body):
    """Run registered program `request["strategy"]` (never code) and answer with pseudo-samples.

    `request` holds fields of agents.learning.ccl.base.ProgramRequest (strategy, n, k,
    oversample, seed, r, base, max_rounds, student_classes, mix); the teacher validates them.
    """

    request: dict[str, str | int | float | list[int]]
    x_dense: str = "f16"  # encoding of dense x rows (US, Replay); k-hot rows are packed
    p_enc: str = "f16"
    p_k: int = 10

    def __post_init__(self) -> None:
        if len(self.request) > 32:
            raise ValueError("program request has too many fields")
        _check_encodings(self.x_dense, self.p_enc, self.p_k)


class PseudoReply(Body):
    """The teacher's classes and the pseudo-samples the program produced for them."""

    classes: list[int]
    pseudo: PseudoWire
    shortfall: dict[int, int] = msgspec.field(default_factory=dict)
    queries: int = 0


class CpmQuery(Body):
    """Explicit queries (the Prior strategy), answered with plain CPMs."""

    queries: QueryBlock
    p_enc: str = "f16"
    p_k: int = 10

    def __post_init__(self) -> None:
        _check_encodings("f16", self.p_enc, self.p_k)


class CpmReply(Body):
    classes: list[int]
    cpms: CpmBlock


def to_plain(body: Body) -> dict[str, Any]:
    """A body as the plain dict the learning code's decoders take (bytes stay bytes)."""
    return msgspec.to_builtins(body, builtin_types=(bytes,))


def from_plain(cls: type[Body], data: dict[str, Any]) -> Body:
    """Build a typed body from the learning code's plain dict (validates the schema)."""
    return msgspec.convert(data, cls)


register(PROGRAM_QUERY, ProgramQuery)
register(PSEUDO_REPLY, PseudoReply)
register(CPM_QUERY, CpmQuery)
register(CPM_REPLY, CpmReply)
