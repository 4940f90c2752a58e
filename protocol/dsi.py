"""DSI message bodies (Appendix A): statistics messages, acknowledgements, models, control.

A statistics message has one kind per wire encoding, so the ledger's per-kind counts show
which encoding was sent and its bytes: `stats.dense` (upper triangle of R, Q, yy as float64)
and `stats.raw` (the samples X, Y). Their bodies are `protocol.stats.StatsDense` /
`StatsRaw`, which carry the sender's statistics sequence number `seq`; their byte strings
are checked by `protocol.stats.decode_stats` (length, finiteness, PSD), not on decode: a
body that parses can still be refused.
"""

from __future__ import annotations

import math
from typing import Annotated

from msgspec import Meta

from protocol.messages import Body, Count, register
from protocol.stats import StatsBody, StatsDense, StatsRaw, check_header, mode_of

__all__ = ["StatsBody", "StatsDense", "StatsRaw"]  # re-exported: the statistics bodies

STATS_DENSE = "stats.dense"
STATS_RAW = "stats.raw"
STATS_ACK = "stats.ack"
STATS_QUERY = "stats.query"
MODEL_QUERY = "model.query"
MODEL_REPLY = "model.reply"
SESSION = "control.dsi_session"
SESSION_REPORT = "control.dsi_session_report"
EVALUATE = "control.dsi_evaluate"
EVAL_REPORT = "control.dsi_eval_report"

class StatsAck(Body):
    """Aggregator -> node: the message is durably in the total (or was already)."""

    seq: Count
    accepted: bool  # False: a duplicate or re-sent (robot, seq), which changed nothing
    count: Count  # samples in the aggregator's total after this message
    messages: Count  # distinct (robot, seq) messages in the total


class StatsQuery(Body):
    """Peer -> node (p2p topology): send me your newest (cumulative) statistics message."""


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
    """Supervisor -> node: observe training session `session` (index in date order) now."""

    session: int
    date: str

    def __post_init__(self) -> None:
        if not 0 <= self.session < 1000 or len(self.date) > 32:
            raise ValueError("session index out of range or date too long")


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

    def __post_init__(self) -> None:
        if self.encoding not in ("dense", "raw", ""):
            raise ValueError(f"encoding must be dense, raw or \"\", got {self.encoding!r}")


class DsiEvaluate(Body):
    """Supervisor -> node: adopt the fleet's W now and report accuracy on your test data."""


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
                    (STATS_QUERY, StatsQuery), (MODEL_QUERY, ModelQuery),
                    (MODEL_REPLY, ModelReply), (SESSION, DsiSession),
                    (SESSION_REPORT, DsiSessionReport), (EVALUATE, DsiEvaluate),
                    (EVAL_REPORT, DsiEvalReport)):
    register(_kind, _cls)
