"""DSI message bodies (Appendix A): statistics messages, acknowledgements, models, control.

A statistics message has one kind per wire encoding, so the ledger's per-kind counts show
which encoding was sent and its bytes: `stats.dense` (upper triangle of R, Q, yy as float64)
and `stats.raw` (the samples X, Y). Their bodies are `protocol.stats.StatsDense` /
`StatsRaw`, which carry the sender's statistics sequence number `seq`; their byte strings
are checked by `protocol.stats.decode_stats` (length, finiteness, PSD), not on decode: a
body that parses can still be refused. A message larger than one chunk travels as
`stats.dense.chunk` / `stats.raw.chunk` (protocol.chunks), one kind per encoding again.
Nodes publish their statistics on their own `stats` key; the aggregator publishes a
`stats.receipt` on its `stats` key once a message is durably in its total.
"""

from __future__ import annotations

import math
from typing import Annotated

from msgspec import Meta

from protocol.chunks import DenseChunk, RawChunk
from protocol.messages import Body, Count, register
from protocol.stats import StatsBody, StatsDense, StatsRaw, check_header, mode_of

# re-exported: the statistics bodies and their chunks
__all__ = ["DenseChunk", "RawChunk", "StatsBody", "StatsDense", "StatsRaw"]

STATS_DENSE = "stats.dense"
STATS_RAW = "stats.raw"
STATS_ACK = "stats.ack"
STATS_DENSE_CHUNK = "stats.dense.chunk"
STATS_RAW_CHUNK = "stats.raw.chunk"
STATS_RECEIPT = "stats.receipt"
MODEL_QUERY = "model.query"
MODEL_REPLY = "model.reply"
SESSION = "control.dsi_session"
SESSION_REPORT = "control.dsi_session_report"
EVALUATE = "control.dsi_evaluate"
EVAL_REPORT = "control.dsi_eval_report"
# What a node publishes on its `stats` key: a whole message or one chunk of it.
STATS_KINDS = frozenset({STATS_DENSE, STATS_RAW, STATS_DENSE_CHUNK, STATS_RAW_CHUNK})


class StatsAck(Body):
    """Aggregator -> node: the message is durably in the total (or was already)."""

    seq: Count
    accepted: bool  # False: a duplicate or re-sent (robot, seq), which changed nothing
    count: Count  # samples in the aggregator's total after this message
    messages: Count  # distinct (robot, seq) messages in the total


class StatsReceipt(Body):
    """Aggregator -> everyone (a publication): `robot`'s statistics message `seq` is durably
    in the total (`accepted`), was already (`accepted` false, no `error`), or was refused
    whole (`error` = the refusal's code, `detail` why)."""

    robot: str
    seq: Count
    accepted: bool
    count: Count  # samples in the aggregator's total after this message
    messages: Count  # distinct (robot, seq) messages in the total
    error: str  # "" unless refused
    detail: str  # "" unless refused

    def __post_init__(self) -> None:
        if len(self.robot) > 64 or len(self.error) > 32 or len(self.detail) > 2000:
            raise ValueError("robot, error or detail too long")


class ModelQuery(Body):
    """Ask for the current W = (R + lam I)^-1 Q."""


class ModelReply(Body):
    """W as float64 little-endian, row-major [dim, classes]; `count` samples behind it."""

    dim: int
    classes: int
    count: int
    messages: int
    lam: float
    W: bytes

    def __post_init__(self) -> None:
        check_header(self.dim, self.classes, self.count, 0)
        if not (math.isfinite(self.lam) and self.lam >= 0):
            raise ValueError("lam must be finite and >= 0")
        if len(self.W) != 8 * self.dim * self.classes:
            raise ValueError(f"W has {len(self.W)} bytes, expected 8 * dim * classes")


class DsiSession(Body):
    """Supervisor -> node: observe training session `session` (index in date order) now, or
    its part `shard` when the scenario cuts every session into shards."""

    session: int
    date: str
    shard: int  # 0 when sessions are not cut into shards

    def __post_init__(self) -> None:
        if not 0 <= self.session < 1000 or len(self.date) > 32:
            raise ValueError("session index out of range or date too long")
        if not 0 <= self.shard < 1000:
            raise ValueError("shard out of range")


class DsiSessionReport(Body):
    """Node -> supervisor: what the node accumulated and sent for one session."""

    session: Annotated[int, Meta(ge=0, lt=1000)]
    date: Annotated[str, Meta(max_length=32)]
    samples: Count  # training frames observed
    admitted: Count  # frames admitted into the statistics (entropy filter, teacher labels)
    test_samples: Count
    seq: Annotated[int, Meta(ge=-1)]  # the statistics message's seq (-1: nothing sent)
    encoding: str  # "dense", "raw" or "" (nothing sent)
    payload_bytes: Count  # array bytes of the statistics (protocol.stats.payload_nbytes)
    message_bytes: Count  # the whole statistics message as it crossed the bus (0 in p2p)
    accepted: bool  # the aggregator added it (False: duplicate; True in p2p)
    total_count: Annotated[int, Meta(ge=-1)]  # samples in the aggregator's total (-1: p2p)
    withheld: Count  # admitted samples held back so far (a class below min_class_count)
    chunks: Count  # samples published to carry the statistics (0: nothing sent)

    def __post_init__(self) -> None:
        if self.encoding not in ("dense", "raw", ""):
            raise ValueError(f"encoding must be dense, raw or \"\", got {self.encoding!r}")


class DsiEvaluate(Body):
    """Supervisor -> node: adopt the fleet's W now and report accuracy on your test data.

    `expect`: robot -> the last statistics seq it published; a p2p node first waits until it
    holds every one of them (star nodes ignore it: the aggregator acknowledged each)."""

    expect: dict[str, Count]  # {} in star


class DsiEvalReport(Body):
    """Node -> supervisor: accuracy of the adopted W on the node's own test frames."""

    count: Count  # samples behind the adopted W
    messages: Count  # statistics messages behind it
    test_samples: Count
    correct: Count
    accuracy: float
    class_correct: dict[int, Count]  # per true class: correct predictions (macro accuracy)
    class_total: dict[int, Count]  # per true class: test frames
    w_digest: Annotated[str, Meta(max_length=64)]  # blake2b-128 of W's wire bytes
    fetched_bytes: Count  # bytes this node received to obtain W (model or peers' statistics)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.accuracy) and 0.0 <= self.accuracy <= 1.0):
            raise ValueError("accuracy must be a finite number in [0, 1]")


def encoding(body: StatsBody) -> str:
    return mode_of(body)


for _kind, _cls in ((STATS_DENSE, StatsDense), (STATS_RAW, StatsRaw), (STATS_ACK, StatsAck),
                    (STATS_DENSE_CHUNK, DenseChunk), (STATS_RAW_CHUNK, RawChunk),
                    (STATS_RECEIPT, StatsReceipt), (MODEL_QUERY, ModelQuery),
                    (MODEL_REPLY, ModelReply), (SESSION, DsiSession),
                    (SESSION_REPORT, DsiSessionReport), (EVALUATE, DsiEvaluate),
                    (EVAL_REPORT, DsiEvalReport)):
    register(_kind, _cls)
