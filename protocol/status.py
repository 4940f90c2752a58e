"""Presence: who a live robot is (`status.query` on its `status` endpoint, `status.reply`).

A liveliness token (`fleet/<run>/<robot>/alive`) says that a robot is there; its status reply
says what it is: role, session, scenario j, seed and a digest of its whole plan, so that a
supervisor can adopt a robot that is already serving and check that it is the one its plan
needs. Status traffic is outside the run's books: robots answer it on their transport thread
(also while busy with a stage), never log it, and number the replies apart (docs/protocol.md).
"""

from __future__ import annotations

from typing import Annotated

import msgspec
from msgspec import Meta

from protocol.messages import Body, register

STATUS_QUERY = "status.query"
STATUS_REPLY = "status.reply"

ROLES = ("student", "teacher", "dsi", "aggregator", "peer")  # peer: a living-fleet robot

ShortText = Annotated[str, Meta(max_length=64)]
MAX_SESSIONS = 64  # dates one status reply may name (a DSI node works on at most 25)
# `session`: one NCLT date, or a DSI node's dates comma-joined ("" for an aggregator); each
# date 1..64 characters without a comma. Checked on decode (a receiver's check).
Sessions = Annotated[str, Meta(max_length=MAX_SESSIONS * 65 - 1,
                               pattern=f"^([^,]{{1,64}}(,[^,]{{1,64}}){{0,{MAX_SESSIONS - 1}}})?$")]


def session_dates(session: str) -> list[str]:
    """The dates a status reply's `session` names, in order ([] for "")."""
    return session.split(",") if session else []


MAX_STRATEGIES = 256  # strategies one status reply may advertise


class StrategyInfo(msgspec.Struct, forbid_unknown_fields=True):
    """A query strategy a robot can answer: its name and the version of the package that
    ships it (the fleet's own version for a built-in)."""

    name: Annotated[str, Meta(min_length=1, max_length=32)]
    version: ShortText


class StatusQuery(Body):
    """Anyone holding the fleet's credential -> robot: who are you?"""


class StatusReply(Body):
    """A robot's identity in its run, and where its logs are."""

    robot: ShortText
    run: ShortText
    role: ShortText  # student, teacher, dsi, aggregator, peer
    index: Annotated[int, Meta(ge=0, le=100_000)]  # model id i of the paper (0 = student)
    session: Sessions  # its NCLT date; a DSI node's dates comma-joined; "" for an aggregator
    scenario: Annotated[int, Meta(ge=0, le=100_000)]  # j of the paper's protocol
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1)]
    plan: Annotated[str, Meta(pattern="^[0-9a-f]{32}$")]  # blake2b-128 of its plan
    service: bool  # started alone (`fleet robot`), not by a supervisor it would die with
    host: Annotated[str, Meta(max_length=255)]
    pid: Annotated[int, Meta(ge=0)]
    log_dir: Annotated[str, Meta(max_length=4096)]  # where it writes robots/<id>.mcap
    endpoints: Annotated[list[ShortText], Meta(max_length=16)]  # the endpoints it serves
    # The programs it answers (a teacher, a peer; [] for the others), built-in and plugins.
    strategies: Annotated[list[StrategyInfo], Meta(max_length=MAX_STRATEGIES)]

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"role must be one of {', '.join(ROLES)}, got {self.role!r}")


register(STATUS_QUERY, StatusQuery)
register(STATUS_REPLY, StatusReply)
