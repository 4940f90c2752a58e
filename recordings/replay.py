"""Replay a recording and judge it: identical, equivalent (floats within tolerance), diverged."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from protocol.tolerance import Digest, FloatBlock, FloatScalar, Rule, float_fields
from recordings.fleet_file import recording_path
from recordings.mcap_io import Recorded, iter_fleet, read_messages

ENVELOPE_FIELDS = ("v", "kind", "run", "src", "dst", "seq", "stage", "t", "body")
IGNORED = frozenset({"t"})  # send time: the one field that legitimately differs


@dataclass(frozen=True)
class Recording:
    """A fleet.mcap: its `fleet` metadata record, its messages, and every metadata record."""

    metadata: dict[str, str]
    messages: list[Recorded]
    metadata_records: dict[str, dict[str, str]] = field(default_factory=dict)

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
    path = recording_path(path)  # BadRecording (a ValueError): what the file is instead
    _, meta, _ = read_messages(path)
    return Recording(meta["fleet"], list(iter_fleet(path)), meta)


IDENTICAL, EQUIVALENT, DIVERGED = "identical", "equivalent", "diverged"


@dataclass(frozen=True)
class Divergence:
    """The first message that differs beyond what float rounding explains."""

    key: str
    src: str
    seq: int
    field: str
    recorded: str
    replayed: str
    reason: str = "structural"  # "structural" (kinds, keys, shapes, discrete values) or "numeric"

    def __str__(self) -> str:
        return (f"first divergence ({self.reason}): {self.key} message {self.src}#{self.seq}, "
                f"field {self.field}\n  recorded: {self.recorded}\n  replayed: {self.replayed}")


@dataclass(frozen=True)
class Deviation:
    """The largest float deviation seen in one field (kind and dotted path), and its bound."""

    kind: str
    field: str
    largest: float  # max |a - b| / scale over every message of the kind (scalars: max |a - b|)
    tolerance: float
    where: str  # the message with the largest deviation, `src#seq`


@dataclass
class Verdict:
    """What a replay found: identical, equivalent within the stated tolerances, or diverged."""

    verdict: str
    messages: int
    divergence: Divergence | None = None
    deviations: list[Deviation] = field(default_factory=list)

    def summary(self) -> str:
        lines = [f"{self.verdict}: {self.messages} messages"]
        if self.divergence is not None:
            lines.append(str(self.divergence))
        for d in self.deviations:
            lines.append(f"  {d.kind} {d.field}: largest deviation {d.largest:.3g} "
                         f"(tolerance {d.tolerance:.3g}) at {d.where}")
        return "\n".join(lines)


def envelope_src(r: Recorded) -> str:
    """The sender of a recorded message."""
    return str(_plain(r)[3])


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


@dataclass
class _Judge:
    """Walks one message pair; records float deviations and digest pairings as it goes."""

    kind: str
    where: str
    rules: dict[str, Rule]
    exact: bool
    deviations: dict[tuple[str, str], Deviation]
    digests: dict[str, str]  # recorded digest -> replayed digest (must stay a bijection)
    digests_back: dict[str, str]
    differs: bool = False  # any difference at all (for the identical verdict)

    def first_diff(self, a: Any, b: Any, path: str) -> tuple[str, str, str, str] | None:
        """(path, recorded, replayed, reason) of the first difference beyond tolerance."""
        if type(a) is not type(b):
            self.differs = True
            return path, _short(a), _short(b), "structural"
        if isinstance(a, dict):
            for k in sorted(set(a) | set(b), key=str):
                if k not in a or k not in b:
                    self.differs = True
                    return (f"{path}.{k}", _short(a.get(k, "<absent>")),
                            _short(b.get(k, "<absent>")), "structural")
                d = self.first_diff(a[k], b[k], f"{path}.{k}")
                if d:
                    return d
            return None
        if isinstance(a, list):
            for i, (x, y) in enumerate(zip(a, b, strict=False)):
                d = self.first_diff(x, y, f"{path}[{i}]")
                if d:
                    return d
            if len(a) != len(b):
                self.differs = True
                return f"{path} (length)", str(len(a)), str(len(b)), "structural"
            return None
        if a == b:
            return None
        self.differs = True
        rule = self.rules.get(path.removeprefix("body."))
        if isinstance(rule, FloatBlock) and isinstance(a, bytes):
            d = self._block(a, b, path, rule)
        elif isinstance(rule, FloatScalar) and isinstance(a, float):
            d = self._scalar(a, b, path, rule)
        elif isinstance(rule, Digest) and isinstance(a, str):
            d = self._digest(a, b, path)
        else:
            return self._exact_diff(a, b, path)
        if d is None and self.exact:  # within tolerance, but --exact wants the same bytes
            d = (*self._exact_diff(a, b, path)[:3], "numeric, within tolerance")
        return d

    def _exact_diff(self, a: Any, b: Any, path: str) -> tuple[str, str, str, str]:
        if isinstance(a, bytes):
            off = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y),
                       min(len(a), len(b)))
            return (f"{path} (byte {off})", _short(a[off:off + 16]) + f" of {len(a)}",
                    _short(b[off:off + 16]) + f" of {len(b)}", "structural")
        return path, _short(a), _short(b), "structural"

    def _note(self, path: str, dev: float, tol: float) -> None:
        key = (self.kind, path)
        old = self.deviations.get(key)
        if old is None or dev > old.largest:
            self.deviations[key] = Deviation(self.kind, path, dev, tol, self.where)

    def _block(self, a: bytes, b: bytes, path: str,
               rule: FloatBlock) -> tuple[str, str, str, str] | None:
        size = np.dtype(rule.dtype).itemsize
        if len(a) != len(b) or (len(a) - rule.prefix) % size or len(a) < rule.prefix:
            return self._exact_diff(a, b, path)
        if a[:rule.prefix] != b[:rule.prefix]:
            return self._exact_diff(a[:rule.prefix], b[:rule.prefix], path + " (indices)")
        x = np.frombuffer(a, rule.dtype, offset=rule.prefix).astype(np.float64)
        y = np.frombuffer(b, rule.dtype, offset=rule.prefix).astype(np.float64)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            return self._exact_diff(a, b, path)
        diff = np.abs(x - y)
        i = int(np.argmax(diff)) if diff.size else 0
        scale = max(float(np.max(np.abs(x))) if x.size else 0.0, np.finfo(rule.dtype).tiny)
        dev = float(diff[i]) / scale if diff.size else 0.0
        self._note(path, dev, rule.rtol)
        if dev > rule.rtol:
            return (f"{path} (value {i})", f"{x[i]!r} (block scale {scale:.3g})", repr(y[i])
                    + f" (deviation {dev:.3g} > tolerance {rule.rtol:.3g})", "numeric")
        return None

    def _scalar(self, a: float, b: float, path: str,
                rule: FloatScalar) -> tuple[str, str, str, str] | None:
        dev = abs(a - b)
        self._note(path, dev, rule.atol)
        if not dev <= rule.atol:
            return path, repr(a), f"{b!r} (deviation {dev:.3g} > tolerance {rule.atol:.3g})", \
                "numeric"
        return None

    def _digest(self, a: str, b: str, path: str) -> tuple[str, str, str, str] | None:
        # The same recorded W must map to the same replayed W, and no two recorded Ws to one.
        if self.digests.setdefault(a, b) != b or self.digests_back.setdefault(b, a) != a:
            return (path, _short(a), _short(b) + " (robots that agreed on W no longer agree, "
                    "or the reverse)", "structural")
        return None


def _identified(msgs: list[Recorded]) -> list[tuple[tuple[str, int, int], Recorded, list[Any]]]:
    """Messages keyed by (sender, seq, k): k counts re-sends of the same message (a duplicate
    fault sends the same bytes twice)."""
    seen: dict[tuple[str, int], int] = {}
    out = []
    for r in msgs:
        e = _plain(r)
        k = seen.get((e[3], e[5]), 0)
        seen[(e[3], e[5])] = k + 1
        out.append(((e[3], e[5], k), r, e))
    return out


def compare(recorded: list[Recorded], replayed: list[Recorded], *,
            exact: bool = False) -> Verdict:
    """Judge a replay against its recording, pairing messages by (sender, sequence number).

    Every envelope field but the send time `t` and every discrete body field must match;
    float fields (protocol.tolerance) may differ within their tolerance. `exact` demands
    byte-for-byte equality (send times aside).
    """
    fresh = {}
    for ident, r, e in _identified(replayed):
        fresh[ident] = (r, e)
    seen = set()
    deviations: dict[tuple[str, str], Deviation] = {}
    digests: dict[str, str] = {}
    back: dict[str, str] = {}
    differs = False

    def diverged(div: Divergence) -> Verdict:
        return Verdict(DIVERGED, len(recorded), div, sorted(deviations.values(),
                                                            key=lambda d: (d.kind, d.field)))

    for ident, r, e in _identified(recorded):
        seen.add(ident)
        twin = fresh.get(ident)
        if twin is None:
            return diverged(Divergence(r.topic, e[3], e[5], "(message)",
                                       f"{e[1]} ({len(r.data)} B)", "<not sent>"))
        r2, e2 = twin
        if r2.topic != r.topic:
            return diverged(Divergence(r.topic, e[3], e[5], "(key)", r.topic, r2.topic))
        kind = e[1] if isinstance(e[1], str) else ""
        judge = _Judge(kind, f"{e[3]}#{e[5]}", float_fields(kind, e[8]), exact, deviations,
                       digests, back)
        for name, a, b in zip(ENVELOPE_FIELDS, e, e2, strict=True):
            if name in IGNORED:
                continue
            d = judge.first_diff(a, b, name)
            if d:
                return diverged(Divergence(r.topic, e[3], e[5], d[0], d[1], d[2], d[3]))
        differs = differs or judge.differs
    for ident, (r2, e2) in sorted(fresh.items()):
        if ident not in seen:
            return diverged(Divergence(r2.topic, e2[3], e2[5], "(message)", "<not recorded>",
                                       f"{e2[1]} ({len(r2.data)} B)"))
    devs = sorted((d for d in deviations.values() if d.largest > 0),
                  key=lambda d: (d.kind, d.field))
    return Verdict(EQUIVALENT if differs else IDENTICAL, len(recorded), None, devs)
