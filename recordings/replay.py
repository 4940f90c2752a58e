"""Replay a recording: re-send the supervisor's requests verbatim, diff what comes back."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from recordings.mcap_io import Recorded, iter_fleet, read_messages

ENVELOPE_FIELDS = ("v", "kind", "run", "src", "dst", "seq", "stage", "t", "body")
IGNORED = frozenset({"t"})  # send time: the one field that legitimately differs


@dataclass(frozen=True)
class Recording:
    metadata: dict[str, str]
    messages: list[Recorded]

    @property
    def scenario_text(self) -> str:
        return self.metadata["scenario"]

    @property
    def run_id(self) -> str:
        return self.metadata["run_id"]

    def requests_from(self, robot: str) -> list[Recorded]:
        """Messages `robot` sent, in its own sequence order."""
        mine = [(r, _plain(r)) for r in self.messages]
        return [r for r, e in sorted(((r, e) for r, e in mine if e[3] == robot),
                                     key=lambda re: re[1][5])]


def load(path: str | Path) -> Recording:
    """Read a fleet.mcap and its `fleet` metadata record (scenario text, seed, run id, version)."""
    _, meta, _ = read_messages(path)
    if "fleet" not in meta or "scenario" not in meta["fleet"] or "run_id" not in meta["fleet"]:
        raise ValueError(f"{path}: no 'fleet' metadata record with scenario and run_id")
    return Recording(meta["fleet"], list(iter_fleet(path)))


@dataclass(frozen=True)
class Divergence:
    key: str
    src: str
    seq: int
    field: str
    recorded: str
    replayed: str

    def __str__(self) -> str:
        return (f"first divergence: {self.key} message {self.src}#{self.seq}, field {self.field}\n"
                f"  recorded: {self.recorded}\n  replayed: {self.replayed}")


def _plain(r: Recorded) -> list[Any]:
    v = msgpack.unpackb(r.data, strict_map_key=False)
    if not isinstance(v, list) or len(v) != len(ENVELOPE_FIELDS):
        raise ValueError(f"{r.topic}: not a protocol envelope")
    return v


def _short(v: Any) -> str:
    if isinstance(v, bytes):
        return f"<{len(v)} bytes {v[:16].hex()}{'…' if len(v) > 16 else ''}>"
    text = repr(v)
    return text if len(text) <= 120 else text[:117] + "..."


def _first_diff(a: Any, b: Any, path: str) -> tuple[str, str, str] | None:
    if type(a) is not type(b):
        return path, _short(a), _short(b)
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{path}.{k}", _short(a.get(k, "<absent>")), _short(b.get(k, "<absent>"))
            d = _first_diff(a[k], b[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            d = _first_diff(x, y, f"{path}[{i}]")
            if d:
                return d
        if len(a) != len(b):
            return f"{path} (length)", str(len(a)), str(len(b))
        return None
    if isinstance(a, bytes) and a != b:
        off = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y),
                   min(len(a), len(b)))
        return (f"{path} (byte {off})", _short(a[off:off + 16]) + f" of {len(a)}",
                _short(b[off:off + 16]) + f" of {len(b)}")
    return None if a == b else (path, _short(a), _short(b))


def compare(recorded: list[Recorded], replayed: list[Recorded]) -> Divergence | None:
    """The first recorded message (in log order) whose replayed twin differs, else None."""
    fresh = {}
    for r in replayed:
        e = _plain(r)
        fresh[(e[3], e[5])] = (r, e)
    seen = set()
    for r in recorded:
        e = _plain(r)
        ident = (e[3], e[5])
        seen.add(ident)
        twin = fresh.get(ident)
        if twin is None:
            return Divergence(r.topic, e[3], e[5], "(message)", f"{e[1]} ({len(r.data)} B)",
                              "<not sent>")
        r2, e2 = twin
        if r2.topic != r.topic:
            return Divergence(r.topic, e[3], e[5], "(key)", r.topic, r2.topic)
        for name, a, b in zip(ENVELOPE_FIELDS, e, e2, strict=True):
            if name in IGNORED:
                continue
            d = _first_diff(a, b, name)
            if d:
                return Divergence(r.topic, e[3], e[5], *d)
    for ident, (r2, e2) in sorted(fresh.items()):
        if ident not in seen:
            return Divergence(r2.topic, e2[3], e2[5], "(message)", "<not recorded>",
                              f"{e2[1]} ({len(r2.data)} B)")
    return None
