"""DSI node robot (Appendix A): observes its own sessions, sends sufficient statistics, adopts W.

Each node builds only the sessions the supervisor hands it, from the seed (no data crosses the
bus), accumulates R = sum x x^T and Q = sum x y^T with `DsiNode` and sends them: to the
aggregator as one increment per session (`topology = "star"`, delta messages), or keeps its
whole history for peers to fetch (`"p2p"`, cumulative messages). On `control.dsi_evaluate`
it adopts the fleet's W = (R + lam I)^-1 Q (fetched from the aggregator, or solved locally
from every peer's statistics) and reports accuracy on its own test frames.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.dsi_config import DsiConfig
from agents.learning.analytic import Aggregator, DsiNode, Statistics
from agents.learning.analytic.fleet_data import (  # no torch in robots
    RidgeTeacher,
    SessionData,
    evaluate,
    session_data,
    w_bytes,
    w_digest,
)
from agents.robot import Robot
from bus_sim.bus import BusUnavailable
from bus_sim.world import World, WorldConfig
from protocol import dsi, keys
from protocol import messages as m
from protocol import stats as wire
from protocol.envelope import Envelope, ProtocolError

SEND_ATTEMPTS = 3  # a statistics message whose ack is lost is re-sent with the same seq


def observe(node: DsiNode, data: SessionData, teacher: RidgeTeacher | None) -> int:
    """Accumulate one session's training frames; return how many were admitted."""
    if teacher is None:
        return node.observe_labels(data.X_train, data.y_train)
    return node.observe_teacher(data.X_train, teacher.probs(data.X_train))  # H(P) < tau


class DsiNodeRobot(Robot):
    """params: `dsi` (the scenario's [dsi] table), `peers` (all node ids), `aggregator`."""

    def setup(self) -> None:
        c = self.cfg
        self.dsi = DsiConfig.model_validate(c.params["dsi"])
        self.peers: list[str] = list(c.params["peers"])
        self.aggregator: str | None = c.params.get("aggregator")
        self.world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.dim = self.world.cfg.descriptor_dim
        self.classes = self.world.s2_num_classes(self.dsi.pattern)
        mode = "delta" if self.dsi.topology == "star" else "cumulative"
        self.node = DsiNode(c.robot, self.dim, self.classes, tau=self.dsi.tau, mode=mode,
                            allow_raw=self.dsi.allow_raw)
        self.teacher = (RidgeTeacher(self.world, self.dsi, c.seed) if self.dsi.labels == "teacher"
                        else None)
        self.tests: list[tuple[np.ndarray, np.ndarray]] = []
        self.latest: dsi.StatsBody | None = None  # p2p: the newest cumulative message
        self.W: np.ndarray | None = None
        self.W_meta = (0, 0)  # (count, messages) behind self.W
        self.log(f"DSI node: D = {self.dim}, C = {self.classes}, topology {self.dsi.topology}")

    def control_kinds(self) -> set[str]:
        return {m.SHUTDOWN, dsi.SESSION, dsi.EVALUATE}

    def endpoints(self) -> None:
        if self.dsi.topology == "p2p":
            self.bus.serve(keys.STATS, self.serve_stats, {dsi.STATS_QUERY})
            self.bus.serve(keys.MODEL, self.serve_model, {dsi.MODEL_QUERY})

    def control(self, env: Envelope, body: m.Body) -> m.Body:
        self.bus.stage = env.stage  # our own requests belong to the supervisor's stage
        if isinstance(body, dsi.DsiSession):
            return self.session(body)
        if isinstance(body, dsi.DsiEvaluate):
            return self.evaluate()
        return super().control(env, body)

    # ------------------------------------------------------------------ sessions
    def session(self, body: dsi.DsiSession) -> dsi.DsiSessionReport:
        dates = self.world.training_dates
        if not 0 <= body.session < len(dates) or dates[body.session] != body.date:
            raise ProtocolError("rejected", f"session {body.session} is not {body.date!r}")
        data = session_data(self.world, body.session, body.date, self.dsi, self.cfg.seed)
        admitted = observe(self.node, data, self.teacher)
        self.tests.append((data.X_test, data.y_test))
        report = dict(session=body.session, date=body.date, samples=int(data.y_train.size),
                      admitted=admitted, test_samples=int(data.y_test.size), seq=-1,
                      encoding="", payload_bytes=0, message_bytes=0, accepted=True,
                      total_count=-1)
        stats = self.node.flush()
        if stats is not None:
            report.update(seq=stats.seq, encoding=dsi.encoding(stats),
                          payload_bytes=wire.payload_nbytes(stats))
            if self.aggregator is None:
                self.latest = stats
            else:
                report.update(self._send(stats))
        self.log(f"session {body.session} ({body.date}): {admitted}/{data.y_train.size} "
                 f"admitted, sent {report['encoding'] or 'nothing'} "
                 f"{report['message_bytes']} B")
        return dsi.DsiSessionReport(**report)

    def _send(self, stats: dsi.StatsBody) -> dict[str, Any]:
        """Send one statistics message to the aggregator until it acknowledges it."""
        if self.aggregator is None:
            raise ProtocolError("internal", "p2p node: statistics are fetched, not sent")
        for attempt in range(1, SEND_ATTEMPTS + 1):
            before = self.bus.ledger.sent["bytes"]
            try:
                _, ack = self.bus.request(self.aggregator, keys.STATS, stats,
                                          timeout=self.cfg.timeouts.query_s,
                                          accept={dsi.STATS_ACK})
                break
            except BusUnavailable:
                if attempt == SEND_ATTEMPTS:
                    raise
                self.log(f"no ack for statistics #{stats.seq}; re-sending (same seq)")
        if not isinstance(ack, dsi.StatsAck):  # accept= admits only stats.ack
            raise ProtocolError("unexpected_kind", f"answer {type(ack).__name__} to stats")
        if ack.seq != stats.seq:
            raise ProtocolError("internal", f"ack for seq {ack.seq}, sent {stats.seq}")
        return {"message_bytes": self.bus.ledger.sent["bytes"] - before,
                "accepted": ack.accepted, "total_count": ack.count}

    # ------------------------------------------------------------------ the fleet's W
    def evaluate(self) -> dsi.DsiEvalReport:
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
        else:
            self.W, self.W_meta = self._p2p_solve()
        res = evaluate(self.W, self.tests)
        fetched = self.bus.ledger.received["bytes"] - before
        self.log(f"adopted W ({self.W_meta[0]} samples): accuracy {res['accuracy']:.3f} "
                 f"on {res['test_samples']} own test frames")
        return dsi.DsiEvalReport(count=self.W_meta[0], messages=self.W_meta[1],
                                 w_digest=w_digest(self.W), fetched_bytes=fetched, **res)

    def _p2p_solve(self) -> tuple[np.ndarray, tuple[int, int]]:
        """Fetch every peer's newest (cumulative) statistics; sum in sorted robot order, so
        every node adds the same messages in the same order and ends with the same W."""
        agg = Aggregator(self.dim, self.classes, mode="cumulative", check_psd=self.dsi.check_psd)
        for peer in sorted(self.peers):
            if peer == self.cfg.robot:
                stats = self._latest_or_empty()
            else:
                _, stats = self.bus.request(peer, keys.STATS, dsi.StatsQuery(),
                                            timeout=self.cfg.timeouts.query_s,
                                            accept={dsi.STATS_DENSE, dsi.STATS_RAW})
            try:
                agg.add(peer, stats.seq, stats)  # type: ignore[union-attr, arg-type]
            except wire.StatsValidationError as e:
                raise ProtocolError("internal", f"{peer}'s statistics refused: {e}") from None
        return agg.solve(self.dsi.lam), (agg.count, len(self.peers))

    def _latest_or_empty(self) -> dsi.StatsBody:
        if self.latest is not None:
            return self.latest
        return Statistics(self.dim, self.classes).to_message()

    def serve_stats(self, env: Envelope, body: m.Body) -> m.Body:
        """p2p: our newest cumulative statistics (all we have seen, exact)."""
        return self._latest_or_empty()

    def serve_model(self, env: Envelope, body: m.Body) -> m.Body:
        if self.W is None:
            raise ProtocolError("rejected", "no W yet: evaluate first")
        return dsi.ModelReply(dim=self.dim, classes=self.classes, count=self.W_meta[0],
                              messages=self.W_meta[1], lam=self.dsi.lam, W=w_bytes(self.W))
