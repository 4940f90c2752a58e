"""DSI aggregator robot (Appendix A): validates, sums exactly once, persists, serves W.

Every statistics message is decoded and validated (protocol.stats: shapes, count, finite,
PSD); a bad one is answered with `invalid_body` and changes nothing. Accepted messages are
summed by `Aggregator` once per (sender, seq) — a duplicate or re-sent message is acknowledged
with `accepted = False` and changes nothing — and the total is written durably (tmp file,
fsync, os.replace, fsync of the folder) *before* the acknowledgement leaves, so an
acknowledged message survives a crash of the aggregator. W = (R + lam I)^-1 Q (lam added once,
docs/dsi.md) is served on the `model` endpoint.
"""

from __future__ import annotations

import os
from pathlib import Path

import msgspec
import numpy as np

from agents.dsi_config import DsiConfig
from agents.learning.analytic import Aggregator
from agents.learning.analytic.aggregator import message_digest
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import dsi, keys
from protocol import stats as wire
from protocol.envelope import Envelope, ProtocolError
from protocol.messages import Body

RESTORED = "_restored"  # contribution name of a total reloaded from disk (not a valid robot id)
STATE_VERSION = 2  # 2: the total is a protocol.stats.StatsDense body


class AggregatorState(msgspec.Struct, forbid_unknown_fields=True):
    """The persisted total: the dense statistics and every accepted (robot, seq, digest)."""

    version: int
    run: str
    stats: wire.StatsDense
    seen: list[tuple[str, int, str]]


def state_path(out_dir: str | Path, robot: str) -> Path:
    return Path(out_dir) / f"{robot}.total.msgpack"


def write_atomic(path: Path, data: bytes) -> None:
    """Durable replace: the file holds either the old or the new bytes, never a mix."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself reaches the disk
    finally:
        os.close(fd)


def read_state(path: Path) -> AggregatorState:
    """The persisted total, validated (a file of another version is refused)."""
    try:
        state = msgspec.msgpack.decode(path.read_bytes(), type=AggregatorState)
    except msgspec.ValidationError as e:
        raise ValueError(f"{path}: not an aggregator state file of version {STATE_VERSION}: "
                         f"{e}") from None
    if state.version != STATE_VERSION:
        raise ValueError(f"{path}: not an aggregator state file of version {STATE_VERSION}")
    return state


class AggregatorRobot(Robot):
    """params: `dsi` (the scenario's [dsi] table)."""

    def setup(self) -> None:
        c = self.cfg
        self.dsi = DsiConfig.model_validate(c.params["dsi"])
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.dim = world.cfg.descriptor_dim
        self.classes = world.s2_num_classes(self.dsi.pattern)
        self.agg = Aggregator(self.dim, self.classes, mode="delta",
                                   check_psd=self.dsi.check_psd)
        self.seen: dict[tuple[str, int], str] = {}  # accepted (robot, seq) -> content digest
        self.path = state_path(c.out_dir, c.robot)
        self._W: tuple[int, np.ndarray] | None = None  # (messages, W) cache
        if self.path.exists():
            self._restore()
        self.log(f"aggregator: D = {self.dim}, C = {self.classes}, lam = {self.dsi.lam:g}")

    def _restore(self) -> None:
        state = read_state(self.path)
        if state.run != self.cfg.run:
            raise ValueError(f"{self.path} belongs to run {state.run!r}")
        self.agg.add(RESTORED, 0, state.stats)  # validated like any message
        self.seen = {(r, s): d for r, s, d in state.seen}
        self.log(f"restored {len(self.seen)} messages, {self.agg.count} samples")

    def _persist(self) -> None:
        total = self.agg.total.to_message(allow_raw=False)
        if not isinstance(total, wire.StatsDense):  # allow_raw=False always gives dense sums
            raise ProtocolError("internal", "the aggregator's total is not dense")
        state = AggregatorState(STATE_VERSION, self.cfg.run, total,
                                [(r, s, d) for (r, s), d in sorted(self.seen.items())])
        write_atomic(self.path, msgspec.msgpack.encode(state))

    def endpoints(self) -> None:
        self.bus.serve(keys.STATS, self.stats, {dsi.STATS_DENSE, dsi.STATS_RAW})
        self.bus.serve(keys.MODEL, self.model, {dsi.MODEL_QUERY})

    def stats(self, env: Envelope, body: Body) -> Body:
        if not isinstance(body, dsi.StatsDense | dsi.StatsRaw):  # the bus accepts only these
            raise ProtocolError("unexpected_kind", f"stats endpoint got {type(body).__name__}")
        key = (env.src, body.seq)
        digest = message_digest(body)
        if key in self.seen:  # duplicate or re-send: nothing changes
            if self.seen[key] != digest:
                raise ProtocolError("rejected", f"{env.src} seq {body.seq} was already "
                                    "received with different content")
            return self._ack(body.seq, accepted=False)
        try:
            added = self.agg.add(env.src, body.seq, body)
        except wire.StatsValidationError as e:  # validated before any state change
            raise ProtocolError("invalid_body", f"statistics refused [{e.code}]: {e}") from None
        if not added:  # (cannot happen: self.seen mirrors the aggregator's keys)
            return self._ack(body.seq, accepted=False)
        self.seen[key] = digest
        self._persist()  # durable before the ack leaves
        return self._ack(body.seq, accepted=True)

    def _ack(self, seq: int, *, accepted: bool) -> dsi.StatsAck:
        return dsi.StatsAck(seq=seq, accepted=accepted, count=self.agg.count,
                            messages=len(self.seen))

    def model(self, env: Envelope, body: Body) -> Body:
        if self._W is None or self._W[0] != len(self.seen):
            self._W = (len(self.seen), self.agg.solve(self.dsi.lam))
        return dsi.ModelReply(dim=self.dim, classes=self.classes, count=self.agg.count,
                              messages=len(self.seen), lam=self.dsi.lam,
                              W=np.ascontiguousarray(self._W[1], dtype="<f8").tobytes())
