"""DSI aggregator: sums robots' statistics exactly once per (robot, seq) and solves W."""

from __future__ import annotations

import hashlib

import numpy as np

from protocol import stats as wire

from .statistics import PackedSums, Statistics, check_psd_packed

DELTA = "delta"  # each (robot, seq) message is an increment; the total is their sum
CUMULATIVE = "cumulative"  # each message is a robot's whole history; the newest seq wins


def message_digest(msg: wire.StatsBody) -> str:
    """Content digest of a statistics body: its mode and every field but `seq`."""
    h = hashlib.blake2b(digest_size=16)
    h.update(wire.mode_of(msg).encode())
    for k in sorted(msg.__struct_fields__):
        if k == "seq":
            continue
        v = getattr(msg, k)
        h.update(k.encode())
        h.update(v if isinstance(v, bytes) else repr(v).encode())
    return h.hexdigest()


class Aggregator:
    """Fleet-wide statistics: idempotent under duplicates and re-sends, then W = solve(lam).

    ``mode="delta"``: the total is the sum over distinct (robot, seq) keys; a message whose key
    was seen is ignored (and raises if its content differs from the first one seen).
    ``mode="cumulative"``: each robot's newest seq replaces its older ones, so lost messages
    lose nothing once a later one arrives (memory: one Statistics per robot).
    """

    def __init__(self, dim: int, classes: int, *, mode: str = DELTA, check_psd: bool = True):
        wire.validate_shapes(dim, classes)
        if mode not in (DELTA, CUMULATIVE):
            raise ValueError(f"mode must be {DELTA!r} or {CUMULATIVE!r}, got {mode!r}")
        self.dim, self.classes, self.mode, self.check_psd = int(dim), int(classes), mode, check_psd
        self._seen: dict[tuple[str, int], str | None] = {}
        self._total = Statistics(dim, classes, keep_raw=False)
        # Raw increments wait here and enter R in one syrk per PENDING_ROWS rows: each syrk
        # sweeps all of R (D^2 / 2 entries), so adding 10-sample messages one by one would be
        # bound by memory traffic, not arithmetic.
        self._pending: list[Statistics] = []
        self._pending_rows = 0
        self._latest: dict[str, tuple[int, Statistics]] = {}
        # Dense delta *messages* are summed as they travel, as packed upper triangles: half
        # the memory of a full R (68 MB instead of 134 MB at D = 4,096) and no unpacking per
        # message. Elementwise, the sums are those of the full matrices' upper triangles.
        self._packed: PackedSums | None = None
        self.accepted = 0
        self.duplicates = 0

    PENDING_ROWS = 2048

    def _flush(self) -> None:
        if self._pending:
            merged = Statistics.raw_union(self.dim, self.classes, self._pending)
            self._total += merged  # one syrk straight into R
            self._pending, self._pending_rows = [], 0

    def add(self, robot: str, seq: int, stats: Statistics | wire.StatsBody) -> bool:
        """Add one message (a Statistics or a wire body); False if it was a duplicate/stale."""
        if not isinstance(robot, str) or not robot:
            raise ValueError(f"robot must be a non-empty str, got {robot!r}")
        if isinstance(seq, bool) or not isinstance(seq, int | np.integer) or seq < 0:
            raise ValueError(f"seq must be a non-negative int, got {seq!r}")
        key = (robot, int(seq))
        is_body = isinstance(stats, wire.StatsDense | wire.StatsRaw)
        digest = message_digest(stats) if is_body else None
        if key in self._seen:
            first = self._seen[key]
            if digest is not None and first is not None and first != digest:
                raise ValueError(f"conflicting re-send for robot {robot!r} seq {seq}")
            self.duplicates += 1
            return False
        if self.mode == CUMULATIVE and robot in self._latest and self._latest[robot][0] > seq:
            self._seen[key] = digest
            self.duplicates += 1
            return False
        if self.mode == DELTA and isinstance(stats, wire.StatsDense):
            arrays = wire.dense_arrays(stats)  # validated views of the message's bytes
            if (stats.dim, stats.classes) != (self.dim, self.classes):
                raise wire.StatsValidationError(
                    "shape", f"statistics {(stats.dim, stats.classes)} != aggregator "
                    f"{(self.dim, self.classes)}")
            if self.check_psd:
                check_psd_packed(arrays[0], self.dim)
            self._seen[key] = digest
            if self._packed is None:
                self._packed = PackedSums(self.dim, self.classes)
            self._packed.add(*arrays)
            self.accepted += 1
            return True
        s = Statistics.from_message(stats, check_psd=self.check_psd) if is_body else stats
        if not isinstance(s, Statistics):
            raise TypeError(f"expected Statistics or a statistics message, got {type(s).__name__}")
        if (s.dim, s.classes) != (self.dim, self.classes):
            raise wire.StatsValidationError(
                "shape", f"statistics {(s.dim, s.classes)} != aggregator {(self.dim, self.classes)}"
            )
        # All checks passed: only now change state.
        self._seen[key] = digest
        if self.mode == DELTA and s.is_raw:
            self._pending.append(s)
            self._pending_rows += s.count
            if self._pending_rows >= self.PENDING_ROWS:
                self._flush()
        elif self.mode == DELTA:
            self._total += s
        else:
            self._latest[robot] = (int(seq), s)
        self.accepted += 1
        return True

    @property
    def total(self) -> Statistics:
        """The fleet's summed statistics (a copy in delta mode)."""
        if self.mode == DELTA:
            self._flush()
            if self._packed is None:
                return self._total.copy()
            packed = self._packed.statistics()
            return packed if self._total.count == 0 else self._total.copy() + packed
        out = Statistics(self.dim, self.classes, keep_raw=False)
        for robot in sorted(self._latest):  # fixed order: deterministic float sums
            out += self._latest[robot][1]
        return out

    def total_message(self, seq: int = 0) -> wire.StatsDense:
        """The total as one dense message (delta mode), straight from the packed sums when
        every message was dense (bit for bit what `total.to_message` gives, without the
        D x D round trip)."""
        if self.mode != DELTA:
            raise ValueError("total_message is for delta mode")
        self._flush()
        if self._packed is not None and self._total.count == 0:
            return self._packed.message(seq)
        msg = self.total.to_message(allow_raw=False, seq=seq)
        assert isinstance(msg, wire.StatsDense)  # allow_raw=False always gives dense sums
        return msg

    @property
    def count(self) -> int:
        if self.mode == DELTA:
            return self._total.count + self._pending_rows + (
                self._packed.count if self._packed is not None else 0)
        return sum(s.count for _, s in self._latest.values())

    def robots(self) -> list[str]:
        return sorted({r for r, _ in self._seen})

    def solve(self, lam: float) -> np.ndarray:
        """W = (R_global + lam I)^-1 Q_global, lam added once for the whole fleet."""
        return self.total.solve(lam)
