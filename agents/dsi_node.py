"""DSI node robot (Appendix A): observes its own sessions, publishes sufficient statistics.

Each node builds only the units of work the supervisor hands it (a session, or a shard of
one), from the seed (no data crosses the bus), accumulates R = sum x x^T and Q = sum x y^T
of the released samples with `DsiNode`, and *publishes* one increment per unit on its own
`stats` key (an advanced publication: a cache for late joiners and for samples missed on the
way; a message larger than 1 MiB goes as numbered, checksummed chunks). In the star
topology the aggregator subscribes and publishes a `stats.receipt` once the increment is
durably in its total; the node waits for it (re-publishing on silence). In p2p every node
subscribes to every peer and sums exactly once per (robot, seq) itself. On
`control.dsi_evaluate` a node adopts the fleet's W = (R + lam I)^-1 Q and reports its
accuracy. A journal of its units lets a restarted node rebuild its state exactly.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from agents.dsi_config import DsiConfig
from agents.durable import write_atomic
from agents.learning.analytic import Aggregator, DsiNode
from agents.learning.analytic.dsi_learner import LearnerFailed, solve
from agents.learning.analytic.fleet_data import (  # no torch in robots (but CCL teachers)
    SessionData,
    evaluate,
    feature_dim,
    min_class_count,
    num_classes,
    session_data,
    w_bytes,
    w_digest,
)
from agents.learning.analytic.teachers import Labeller, labeller
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import chunks, dsi, keys
from protocol import messages as m
from protocol import stats as wire
from protocol.envelope import Envelope, ProtocolError
from protocol.status import StatusReply, session_dates

SEND_ATTEMPTS = 3  # an unacknowledged statistics message is re-published with the same seq
JOURNAL_VERSION = 1


class Journal(msgspec.Struct, forbid_unknown_fields=True):
    """What a node has observed, in order, and the last statistics seq acknowledged (star)."""

    version: int
    run: str
    robot: str
    units: list[tuple[int, int]]  # (session, shard) in the order observed
    acked: int = -1


def observe(node: DsiNode, data: SessionData, teacher: Labeller | None) -> int:
    """Accumulate one unit's training frames; return how many were admitted."""
    if teacher is None:
        return node.observe_labels(data.X_train, data.y_train)
    assert data.train_frames is not None and data.descriptors_train is not None
    P = teacher.probs(data.date, data.train_frames, data.descriptors_train)
    return node.observe_teacher(data.X_train, P)  # H(P) < tau


def publication_cache(d: DsiConfig, robot_index: int, dim: int, classes: int) -> int:
    """Samples a node's stats publisher keeps: star, one message (the aggregator acknowledges
    each before the next is sent); p2p, all of the node's messages (a late or restarted peer
    sums every increment)."""
    per = chunks.max_chunks(dim, classes)
    if d.topology == "star":
        return per + 1
    mine = sum(1 for k in d.assignment().values() if k == robot_index)
    return per * max(1, mine) + 1


class DsiNodeRobot(Robot):
    """params: `dsi` (the scenario's [dsi] table), `peers` (all node ids), `aggregator`."""

    def setup(self) -> None:
        c = self.cfg
        self.dsi = DsiConfig.model_validate(c.params["dsi"])
        self.peers: list[str] = list(c.params["peers"])
        self.aggregator: str | None = c.params.get("aggregator")
        self.world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.dim = feature_dim(self.world, self.dsi)  # the descriptors' or the buffer's
        self.classes = num_classes(self.world, self.dsi)
        self.node = DsiNode(c.robot, self.dim, self.classes, tau=self.dsi.tau,
                            allow_raw=self.dsi.allow_raw,
                            min_class_count=min_class_count(self.dsi), keep_history=False)
        index = self.peers.index(c.robot)
        self.teacher = labeller(self.world, self.dsi, c.seed, index,
                                c.learning.experiment_config()
                                if self.dsi.labels == "ccl_teacher" else None)
        self.cache = publication_cache(self.dsi, index, self.dim, self.classes)
        self.tests: list[tuple[np.ndarray, np.ndarray]] = []
        self.unacked: dict[int, dsi.StatsBody] = {}  # star: published, not yet acknowledged
        self.receipts: dict[int, dsi.StatsReceipt] = {}
        # p2p: every node is its own aggregator of every peer's increments (packed sums).
        self.fleet = Aggregator(self.dim, self.classes, check_psd=self.dsi.check_psd)
        self.reassembler = chunks.Reassembler(self.dim, self.classes)  # p2p: peers' chunks
        self.have: dict[str, set[int]] = {}  # p2p: robot -> statistics seqs summed
        self.W: np.ndarray | None = None
        self.W_meta = (0, 0)  # (count, messages) behind self.W
        self.journal_path = Path(c.out_dir) / f"{c.robot}.journal.msgpack"
        self.journal = Journal(JOURNAL_VERSION, c.run, c.robot, [])
        self._rebuilt: list[dsi.StatsBody] = []
        if self.journal_path.exists():
            self._restore()
        self.log(f"DSI node: D = {self.dim}, C = {self.classes}, topology {self.dsi.topology}, "
                 f"publication cache {self.cache} samples")

    # ------------------------------------------------------------------ restart
    def _restore(self) -> None:
        """Rebuild the node from its journal: the same units observed in the same order give
        the same messages, bit for bit (everything follows from the seed)."""
        j = msgspec.msgpack.decode(self.journal_path.read_bytes(), type=Journal)
        if (j.version, j.run, j.robot) != (JOURNAL_VERSION, self.cfg.run, self.cfg.robot):
            raise ValueError(f"{self.journal_path} belongs to another run or robot")
        for session, shard in j.units:
            body = self._observe(session, shard)[1]
            if body is not None and body.seq > j.acked:
                self._rebuilt.append(body)
        self.journal = j
        self.log(f"restored {len(j.units)} units from the journal, statistics seq "
                 f"{self.node.seq}, {len(self._rebuilt)} to publish again")

    def _write_journal(self) -> None:
        write_atomic(self.journal_path, msgspec.msgpack.encode(self.journal))

    # ------------------------------------------------------------------ the bus
    def control_kinds(self) -> set[str]:
        return {m.SHUTDOWN, dsi.SESSION, dsi.EVALUATE}

    def endpoints(self) -> None:
        if self.aggregator is not None:
            self.bus.subscribe(keys.STATS, self.on_receipt, {dsi.STATS_RECEIPT},
                               robot=self.aggregator, history=True, recovery=True)
        else:
            self.bus.subscribe(keys.STATS, self.on_peer, dsi.STATS_KINDS, history=True,
                               recovery=True)
            self.bus.serve(keys.MODEL, self.serve_model, {dsi.MODEL_QUERY})
        for body in self._rebuilt:  # a restarted node: what its peers may still lack
            self._publish(body)
        self._rebuilt = []

    def status(self, env: Envelope, body: m.Body) -> StatusReply:
        """Who this node is: role `dsi`, `session` = the dates of its units of work, each once
        (a session cut into shards is several units of one date), comma-joined in the order
        it works on them (docs/protocol.md, `status.reply`)."""
        reply = super().status(env, body)
        dates = dict.fromkeys(session_dates(self.cfg.session))
        return msgspec.structs.replace(reply, session=",".join(dates))

    def control(self, env: Envelope, body: m.Body) -> m.Body:
        self.bus.stage = env.stage  # our own publications belong to the supervisor's stage
        if isinstance(body, dsi.DsiSession):
            return self.session(body)
        if isinstance(body, dsi.DsiEvaluate):
            return self.evaluate(body)
        return super().control(env, body)

    def _publish(self, body: dsi.StatsBody) -> tuple[int, int]:
        """Publish one statistics message (whole, or chunk by chunk); (bytes, samples)."""
        if self.aggregator is None:
            self.fleet.add(self.cfg.robot, body.seq, body)  # our own increment, summed once
            self.have.setdefault(self.cfg.robot, set()).add(body.seq)
        else:
            self.unacked[body.seq] = body
        before, n = self.bus.ledger.sent["bytes"], 0
        for part in chunks.split(body):
            self.bus.publish(keys.STATS, part, cache=self.cache)
            n += 1
        return self.bus.ledger.sent["bytes"] - before, n

    def on_receipt(self, env: Envelope, body: m.Body) -> None:
        if isinstance(body, dsi.StatsReceipt) and body.robot == self.cfg.robot:
            self.receipts[body.seq] = body
            if self.unacked.pop(body.seq, None) is not None and not body.error:
                self.journal.acked = max(self.journal.acked, body.seq)
                self._write_journal()

    def on_peer(self, env: Envelope, body: m.Body) -> None:
        """p2p: a peer's increment (or a chunk of it): summed once, whole or not at all."""
        if env.src not in self.peers:
            return  # not a node of this fleet
        try:
            if isinstance(body, dsi.DenseChunk | dsi.RawChunk):
                body = self.reassembler.add(env.src, body).body
                if body is None:
                    return
            if isinstance(body, dsi.StatsDense | dsi.StatsRaw):
                if self.fleet.add(env.src, body.seq, body):
                    self.have.setdefault(env.src, set()).add(body.seq)
        except (wire.StatsValidationError, ValueError) as e:
            self.log(f"refused statistics of {env.src}: {e}")

    def _await_receipt(self, body: dsi.StatsBody) -> dsi.StatsReceipt:
        """Spin the bus until the aggregator acknowledges `body`; re-publish on silence."""
        for attempt in range(1, SEND_ATTEMPTS + 1):
            deadline = time.monotonic() + self.cfg.timeouts.query_s
            while body.seq not in self.receipts and time.monotonic() < deadline:
                self.bus.spin_once(timeout=0.05)
            if body.seq in self.receipts:
                break
            if attempt == SEND_ATTEMPTS:
                raise ProtocolError("internal", f"no receipt for statistics #{body.seq} after "
                                    f"{SEND_ATTEMPTS} publications")
            self.log(f"no receipt for statistics #{body.seq}; publishing it again (same seq)")
            self._publish(body)
        r = self.receipts[body.seq]
        if r.error:
            code = r.error if r.error in m.ERROR_CODES else "rejected"
            raise ProtocolError(code, f"the aggregator refused statistics #{body.seq}: "
                                f"{r.detail}")
        return r

    # ------------------------------------------------------------------ units of work
    def _observe(self, session: int, shard: int) -> tuple[SessionData, dsi.StatsBody | None,
                                                          int]:
        dates = self.world.training_dates
        data = session_data(self.world, session, dates[session], self.dsi, self.cfg.seed, shard)
        admitted = observe(self.node, data, self.teacher)
        self.tests.append((data.X_test, data.y_test))
        return data, self.node.flush(), admitted

    def session(self, body: dsi.DsiSession) -> dsi.DsiSessionReport:
        dates = self.world.training_dates
        if not 0 <= body.session < len(dates) or dates[body.session] != body.date:
            raise ProtocolError("rejected", f"session {body.session} is not {body.date!r}")
        if not 0 <= body.shard < self.dsi.shards:
            raise ProtocolError("rejected", f"shard {body.shard} of {self.dsi.shards}")
        for old in list(self.unacked.values()):  # left from before a restart
            self._await_receipt(old)
        data, stats, admitted = self._observe(body.session, body.shard)
        self.journal.units.append((body.session, body.shard))
        self._write_journal()  # before anything leaves: a restart redoes exactly this
        report: dict[str, Any] = dict(
            session=body.session, date=body.date, samples=int(data.y_train.size),
            admitted=admitted, test_samples=int(data.y_test.size), seq=-1, encoding="",
            payload_bytes=0, message_bytes=0, accepted=True, total_count=-1,
            withheld=self.node.withheld, chunks=0)
        if stats is not None:
            sent, n = self._publish(stats)
            report.update(seq=stats.seq, encoding=dsi.encoding(stats),
                          payload_bytes=wire.payload_nbytes(stats), message_bytes=sent,
                          chunks=n)
            if self.aggregator is not None:
                receipt = self._await_receipt(stats)
                report.update(accepted=receipt.accepted, total_count=receipt.count)
        self.log(f"session {body.session} ({body.date}) shard {body.shard}: "
                 f"{admitted}/{data.y_train.size} admitted, {self.node.withheld} held back, "
                 f"published {report['encoding'] or 'nothing'} {report['message_bytes']} B "
                 f"in {report['chunks']} samples")
        return dsi.DsiSessionReport(**report)

    # ------------------------------------------------------------------ the fleet's W
    def evaluate(self, body: dsi.DsiEvaluate) -> dsi.DsiEvalReport:
        before = self.bus.ledger.received["bytes"]
        if self.aggregator is not None:
            _, reply = self.bus.request(self.aggregator, keys.MODEL, dsi.ModelQuery(),
                                        timeout=self.cfg.timeouts.query_s,
                                        accept={dsi.MODEL_REPLY})
            if not isinstance(reply, dsi.ModelReply):  # accept= admits only model.reply
                raise ProtocolError("unexpected_kind", f"answer {type(reply).__name__} to model")
            if (reply.dim, reply.classes) != (self.dim, self.classes):
                raise ProtocolError("internal", "aggregator's W has the wrong shape")
            self.W = np.frombuffer(reply.W, dtype="<f8").reshape(self.dim, self.classes)
            self.W_meta = (reply.count, reply.messages)
            fetched = self.bus.ledger.received["bytes"] - before
        else:
            self._await_peers(body.expect)
            try:  # the scenario's learner (ridge: Appendix A's closed form)
                self.W = solve(self.dsi.learner, self.fleet.total, self.dsi.lam)
            except LearnerFailed as e:
                raise ProtocolError("internal", str(e)) from None
            self.W_meta = (self.fleet.count, self.fleet.accepted)
            fetched = self.bus.received_on(keys.STATS)
        res = evaluate(self.W, self.tests)
        self.log(f"adopted W ({self.W_meta[0]} samples): accuracy {res['accuracy']:.3f} "
                 f"on {res['test_samples']} own test frames")
        return dsi.DsiEvalReport(count=self.W_meta[0], messages=self.W_meta[1],
                                 w_digest=w_digest(self.W), fetched_bytes=fetched, **res)

    def _await_peers(self, expect: dict[str, int]) -> None:
        """p2p: until every peer's increments 0..expect[peer] are summed (they arrive as
        publications, recovered from the peers' caches if missed)."""
        deadline = time.monotonic() + self.cfg.timeouts.query_s

        def missing() -> dict[str, int]:
            return {r: s for r, s in expect.items()
                    if not set(range(s + 1)) <= self.have.get(r, set())}

        while (lack := missing()) and time.monotonic() < deadline:
            self.bus.spin_once(timeout=0.05)
        if lack:
            raise ProtocolError("internal", "statistics never arrived: " + ", ".join(
                f"{r} up to #{s} (have {sorted(self.have.get(r, set()))})"
                for r, s in sorted(lack.items())))

    def serve_model(self, env: Envelope, body: m.Body) -> m.Body:
        if self.W is None:
            raise ProtocolError("rejected", "no W yet: evaluate first")
        return dsi.ModelReply(dim=self.dim, classes=self.classes, count=self.W_meta[0],
                              messages=self.W_meta[1], lam=self.dsi.lam, W=w_bytes(self.W))
