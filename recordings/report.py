"""Knowledge-transfer cost from a recording alone: per link, per kind, per stage."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import msgspec

from protocol.ccl import CPM_REPLY, PSEUDO_REPLY, CpmReply, PseudoReply
from protocol.envelope import ProtocolError, decode
from recordings.fleet_file import recording_path
from recordings.mcap_io import iter_fleet


def _row() -> dict[str, int]:
    return {"messages": 0, "bytes": 0, "pseudo_samples": 0}


def pseudo_samples(kind: str, body: msgspec.Struct) -> int:
    """Pseudo-samples a message carries: program answers and CPM answers (one per row)."""
    if kind == PSEUDO_REPLY and isinstance(body, PseudoReply):
        return body.pseudo.khot.n + body.pseudo.dense.n
    if kind == CPM_REPLY and isinstance(body, CpmReply):
        return body.cpms.n
    return 0


def report(path: str | Path) -> dict[str, object]:
    """Messages, bytes and pseudo-samples of a fleet.mcap, broken down three ways."""
    links: dict[str, dict[str, int]] = defaultdict(_row)
    kinds: dict[str, dict[str, int]] = defaultdict(_row)
    stages: dict[str, dict[str, int]] = defaultdict(_row)
    total = _row()
    undecodable = 0
    # BadRecording: what the file is instead (a robot's own log is counted too)
    for rec in iter_fleet(recording_path(path, fleet_only=False)):
        n = len(rec.data)
        try:
            env, body = decode(rec.data, max_bytes=max(n, 1))
            kind, link, stage = env.kind, f"{env.src}->{env.dst}", str(env.stage)
            ps = pseudo_samples(kind, body)
        except ProtocolError:
            undecodable += 1
            kind, link, stage, ps = "<undecodable>", "?", "?", 0
        for row in (links[link], kinds[kind], stages[stage], total):
            row["messages"] += 1
            row["bytes"] += n
            row["pseudo_samples"] += ps
    return {
        "total_messages": total["messages"],
        "total_bytes": total["bytes"],
        "total_pseudo_samples": total["pseudo_samples"],
        "undecodable_messages": undecodable,
        "by_link": dict(sorted(links.items())),
        "by_kind": dict(sorted(kinds.items())),
        "by_stage": dict(sorted(stages.items(), key=lambda kv: (not kv[0].isdigit(),
                                                               int(kv[0]) if kv[0].isdigit()
                                                               else 0))),
    }
