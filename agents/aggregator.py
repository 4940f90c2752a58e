"""DSI aggregator robot (Appendix A): validates, sums exactly once, persists, serves W.

The nodes publish their statistics on their own `stats` keys; the aggregator subscribes to
all of them (an advanced subscription: history, so a restarted aggregator fetches what the
nodes' caches still hold, and recovery of samples missed on the way), reassembles chunked
messages whole (protocol.chunks), and publishes a `stats.receipt` for each message on its own
`stats` key. It also still answers statistics sent as queries on that key (`stats.ack`).
Every message is decoded and validated (protocol.stats: shapes, count, finite, PSD); a bad
one is refused (`invalid_body`) and changes nothing. Accepted messages are summed by
`Aggregator` once per (sender, seq) — a duplicate or re-sent message is acknowledged with
`accepted = False` and changes nothing — and the total is written durably (tmp file, fsync,
os.replace, fsync of the folder) *before* the acknowledgement leaves, so an acknowledged
message survives a crash of the aggregator. W = (R + lam I)^-1 Q (lam added once,
docs/dsi.md), or the scenario's [dsi] learner (acil, acil-reg, a plugin), is served on the
`model` endpoint.
"""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from agents.dsi_config import DsiConfig
from agents.durable import write_atomic
from agents.learning.analytic import Aggregator
from agents.learning.analytic.aggregator import message_digest
from agents.learning.analytic.dsi_learner import LearnerFailed, solve
from agents.learning.analytic.fleet_data import feature_dim, num_classes
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import chunks, dsi, keys
from protocol import stats as wire
from protocol.envelope import Envelope, ProtocolError
from protocol.messages import Body

RESTORED = "_restored"  # contribution name of a total reloaded from disk (not a valid robot id)
STATE_VERSION = 2  # 2: the total is a protocol.stats.StatsDense body
RECEIPT_CACHE = 4096  # receipts kept for nodes that join, restart or miss one (~150 B each)
__all__ = ["AggregatorRobot", "AggregatorState", "read_state", "state_path", "write_atomic"]


class AggregatorState(msgspec.Struct, forbid_unknown_fields=True):
    """The persisted total: the dense statistics and every accepted (robot, seq, digest)."""

    version: int
    run: str
    stats: wire.StatsDense
    seen: list[tuple[str, int, str]]


def state_path(out_dir: str | Path, robot: str) -> Path:
    return Path(out_dir) / f"{robot}.total.msgpack"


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
        self.peers = set(c.params.get("peers", []))
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.dim = feature_dim(world, self.dsi)  # the descriptors' or the buffer's
        self.classes = num_classes(world, self.dsi)
        self.agg = Aggregator(self.dim, self.classes, mode="delta",
                                   check_psd=self.dsi.check_psd)
        self.seen: dict[tuple[str, int], str] = {}  # accepted (robot, seq) -> content digest
        self.reassembler = chunks.Reassembler(self.dim, self.classes)
        self.strangers: set[str] = set()  # publishers on a stats key that are no node of ours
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
        total = self.agg.total_message()
        state = AggregatorState(STATE_VERSION, self.cfg.run, total,
                                [(r, s, d) for (r, s), d in sorted(self.seen.items())])
        write_atomic(self.path, msgspec.msgpack.encode(state))

    def endpoints(self) -> None:
        self.bus.serve(keys.STATS, self.stats, {dsi.STATS_DENSE, dsi.STATS_RAW})
        self.bus.serve(keys.MODEL, self.model, {dsi.MODEL_QUERY})
        self.bus.subscribe(keys.STATS, self.on_stats, dsi.STATS_KINDS, history=True,
                           recovery=True)

    def on_stats(self, env: Envelope, body: Body) -> None:
        """A node's published statistics (or a chunk of them): summed once, then a receipt."""
        if env.src not in self.peers:
            if env.src not in self.strangers:
                self.strangers.add(env.src)
                self.log(f"ignoring statistics published by {env.src}: not a node of ours")
            return
        seq = body.msg if isinstance(body, dsi.DenseChunk | dsi.RawChunk) else body.seq
        try:
            if isinstance(body, dsi.DenseChunk | dsi.RawChunk):
                done = self.reassembler.add(env.src, body)
                if done.duplicate is not None:  # a message summed before, sent again
                    self._receipt(env.src, self._ack(done.duplicate, accepted=False))
                if done.body is None:
                    return
                body = done.body
            ack = self.stats(env, body)
        except wire.StatsValidationError as e:
            self._receipt(env.src, self._ack(seq, accepted=False), "invalid_body",
                          f"statistics refused [{e.code}]: {e}")
            return
        except ProtocolError as e:
            self._receipt(env.src, self._ack(seq, accepted=False), e.code, e.detail)
            return
        assert isinstance(ack, dsi.StatsAck)  # stats() answers an ack or raises
        self._receipt(env.src, ack)

    def _receipt(self, robot: str, ack: dsi.StatsAck, error: str = "", detail: str = "") -> None:
        self.bus.publish(keys.STATS, dsi.StatsReceipt(
            robot=robot, seq=ack.seq, accepted=ack.accepted, count=ack.count,
            messages=ack.messages, error=error, detail=detail[:2000]), cache=RECEIPT_CACHE)

    def stats(self, env: Envelope, body: Body) -> Body:
        if not isinstance(body, dsi.StatsDense | dsi.StatsRaw):  # the bus accepts only these
            raise ProtocolError("unexpected_kind", f"stats endpoint got {type(body).__name__}")
        if env.src not in self.peers:  # statistics count only from the run's own nodes
            raise ProtocolError("rejected", f"{env.src!r} is not a DSI node of this run")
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
            try:  # the scenario's learner (ridge: Appendix A's closed form)
                self._W = (len(self.seen), solve(self.dsi.learner, self.agg.total, self.dsi.lam))
            except LearnerFailed as e:  # contained: the aggregator keeps its sums and serves
                raise ProtocolError("internal", str(e)) from None
        return dsi.ModelReply(dim=self.dim, classes=self.classes, count=self.agg.count,
                              messages=len(self.seen), lam=self.dsi.lam,
                              W=np.ascontiguousarray(self._W[1], dtype="<f8").tobytes())
