"""Student robot: learns its own session, then from each teacher it meets (paper Sec. III)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from agents.experience import LazySessions
from agents.learning.ccl.experiment import _inputs as model_inputs
from agents.learning.ccl.experiment import build_student, derive_seed
from agents.learning.ccl.pipeline import (
    StudentState,
    ccl_stage,
    make_request,
    prior_queries,
    prior_receive,
    student_receive,
)
from agents.learning.ccl.registry import get_strategy
from agents.learning.ccl.wire import WireEncoding, wire_bytes
from agents.learning.mlp import evaluate
from agents.robot import Robot
from bus_sim.bus import BusUnavailable
from bus_sim.link import LinkSession, LinkSpec, Lost, WindowClosed
from bus_sim.world import World, WorldConfig
from protocol import keys, pseudo
from protocol import messages as m
from protocol.ccl import (
    CpmQuery,
    CpmReply,
    ProgramQuery,
    PseudoReply,
    QueryBlock,
    from_plain,
    to_plain,
)
from protocol.envelope import Envelope, ProtocolError


class Student(Robot):
    """Stage 0: supervised on K classes of its session; stage s: M_s = L-bar(I(M) U I*(T_s)).

    The same learning code as the in-process engine (agents.learning.ccl.experiment) runs
    here, split at the wire, so a condition run through the fleet gives the engine's numbers.
    """

    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.sessions = LazySessions(world)
        self.num_classes = world.num_classes
        self.exp_cfg = c.learning.experiment_config()
        Xt, yt = world.features(world.test_date)
        self.test_X = model_inputs(Xt, self.exp_cfg)
        self.test_y = np.asarray(yt, np.int64)
        self._cache: dict = {}  # stage-0 model, shared by every condition of a sweep
        self.strategy = "rr"
        self.student = self._stage0("rr")
        self.log(f"trained on its session {c.session}, classes {self.student.known.tolist()}")

    def _stage0(self, strategy: str) -> StudentState:
        return build_student(self.sessions, self.cfg.scenario, self.num_classes,
                             seed=self.cfg.seed, strategy=strategy, cfg=self.exp_cfg,
                             cache=self._cache)

    def control_kinds(self) -> set[str]:
        return super().control_kinds() | {m.EVALUATE, m.ENCOUNTER}

    def control(self, env: Envelope, body: m.Body) -> m.Body:
        if isinstance(body, m.Evaluate):
            strategy = body.strategy or "rr"
            try:
                get_strategy(strategy)
            except ValueError as e:
                raise ProtocolError("rejected", str(e)) from None
            # A new condition starts from the stage-0 student (and its buffer, for oracles).
            self.strategy = strategy
            self.student = self._stage0(strategy)
            return self._report(0, "", pseudo_samples=0)
        if isinstance(body, m.Encounter):
            return self._encounter(body)
        return super().control(env, body)

    def _report(self, stage: int, teacher: str, **extra: int) -> m.StageReport:
        acc, macro = evaluate(self.student.model, self.test_X, self.test_y)
        return m.StageReport(stage=stage, teacher=teacher, accuracy=float(acc),
                             macro_accuracy=float(macro),
                             known_classes=self.student.known.tolist(), **extra)

    def _encounter(self, e: m.Encounter) -> m.StageReport:
        """M_s = L-bar( I(M_{s-1}) U I*(teacher) )  (paper Sec. III, multi-robot CCL).

        Over a simulated link (e.link) the student learns from what arrives before the
        window closes; if the teacher is gone or nothing arrives, it keeps its model and
        reports the stage with the outcome named.
        """
        c = self.cfg
        if e.strategy != self.strategy:
            raise ProtocolError("rejected", f"condition started for {self.strategy!r}, "
                                f"encounter asks {e.strategy!r}; evaluate first")
        self.bus.stage = e.stage
        link = None
        if e.link is not None:
            try:
                link = LinkSession(link_spec(e.link),
                                   seed=derive_seed(c.seed, c.scenario, e.stage, "queries")
                                   ^ e.link.seed)
            except ValueError as err:
                raise ProtocolError("rejected", f"link: {err}") from None
        led = self.bus.ledger
        before = led.sent["bytes"] + led.received["bytes"]
        extra: dict = {"n_used": e.n, "p_enc_used": e.p_enc}
        try:
            result = self._learn_from(e, link, extra)
            outcome = "ok"
        except (WindowClosed, Lost, BusUnavailable) as err:
            result, outcome = None, f"{type(err).__name__}: {err}"[:200]
        exchanged = led.sent["bytes"] + led.received["bytes"] - before
        if link is not None:
            extra["link"] = link.report()
        if result is None:  # nothing usable arrived: the model stays as it was
            return self._report(e.stage, e.teacher, pseudo_samples=0, message_bytes=exchanged,
                                outcome=outcome, **extra)
        pseudo_n, sent, qbytes, self_n, queries = result
        return self._report(e.stage, e.teacher, pseudo_samples=pseudo_n, payload_bytes=sent,
                            message_bytes=exchanged, query_bytes=qbytes, self_samples=self_n,
                            teacher_queries=queries, outcome=outcome, **extra)

    def _learn_from(self, e: m.Encounter, link: LinkSession | None,
                    extra: dict) -> tuple[int, int, int, int, int]:
        c, cfg = self.cfg, self.exp_cfg
        q = c.timeouts.query_s
        ask = {"timeout": q, "link": link, "duplicate": e.duplicate}
        _, cls = self.bus.request(e.teacher, keys.CLASSES, m.ClassesQuery(), **ask)
        assert isinstance(cls, m.ClassesReply)
        if cls.num_classes != self.num_classes:
            raise ProtocolError("rejected", f"{e.teacher} has {cls.num_classes} classes, "
                                f"we have {self.num_classes}")
        n, p_enc = e.n, e.p_enc
        if e.budget_aware and link is not None:
            n, p_enc = fit_budget(link, e.strategy, e.n, e.p_enc, len(cls.classes),
                                  len(self.student.known), self.num_classes, e, cfg.rr_k)
            extra.update(n_used=n, p_enc_used=p_enc)
        enc = WireEncoding(x_dense=e.x_dense, p=p_enc, p_k=e.p_k)
        student = self.student
        req = make_request("rr" if e.strategy == "prior" else e.strategy, n, student,
                           seed=derive_seed(c.seed, c.scenario, e.stage, "program"),
                           k=cfg.rr_k, oversample=cfg.oversample, r=cfg.r, base=cfg.base,
                           mix=cfg.mix)
        try:
            if e.strategy == "prior":  # oracle: our own samples are the queries
                X, qmsg = prior_queries(student, n, enc=enc,
                                        seed=derive_seed(c.seed, c.scenario, e.stage, "queries"))
                _, rep = self.bus.request(e.teacher, keys.CPM,
                                          CpmQuery(queries=from_plain(QueryBlock, qmsg),
                                                   p_enc=enc.p, p_k=enc.p_k), **ask)
                assert isinstance(rep, CpmReply)
                reply = to_plain(rep)
                pseudo, tc = prior_receive(X, reply, self.num_classes)
                sent, qbytes = len(reply["cpms"]["p"]), len(qmsg["x"])
                req = replace(req, strategy="prior")
            else:
                _, rep = self.bus.request(
                    e.teacher, keys.PROGRAM,
                    ProgramQuery(request=req.to_dict(), x_dense=enc.x_dense, p_enc=enc.p,
                                 p_k=enc.p_k), **ask)
                assert isinstance(rep, PseudoReply)
                reply = to_plain(rep)
                pseudo, tc = student_receive(reply)
                sent, qbytes = wire_bytes(reply["pseudo"]), 0
        except ValueError as err:  # the teacher's answer failed validation: learn nothing
            raise ProtocolError("invalid_body", f"answer of {e.teacher}: {err}") from None
        res = ccl_stage(student, pseudo, tc, strategy_req=req,
                        seed=derive_seed(c.seed, c.scenario, e.stage, "distill"),
                        config=cfg.train)
        self.student = res.student
        return (pseudo.n, sent, qbytes, res.self_pseudo.n,
                int(reply.get("queries", pseudo.n)))


def link_spec(body: m.Link) -> LinkSpec:
    """The message's link (0 = unlimited) as a LinkSpec."""
    return LinkSpec(bandwidth_bps=body.bandwidth_bps or math.inf, latency_s=body.latency_s,
                    loss=body.loss, window_s=body.window_s or math.inf,
                    retries=body.retries, backoff_s=body.backoff_s)


# Bytes of a program answer / query besides the pseudo-sample rows (envelope, headers,
# class list and counts): measured on this protocol, rounded up.
ANSWER_OVERHEAD = 400
REQUEST_BYTES = 300


def fit_budget(link: LinkSession, strategy: str, n: int, p_enc: str, teacher_classes: int,
               own_classes: int, C: int, e: m.Encounter, k: int) -> tuple[int, str]:
    """The largest N (<= the asked N) and the first encoding (the asked one, then top-k) whose
    answer fits in what is left of the window, with one attempt's latency each way."""
    spec = link.spec
    left = (spec.window_s - link.t - 2 * spec.latency_s) * spec.bandwidth_bps / 8
    left = 0.9 * left - ANSWER_OVERHEAD - REQUEST_BYTES  # a margin for the unforeseen
    for enc in dict.fromkeys((p_enc, "topk")):
        p_row = pseudo.p_row_bytes(enc, C, e.p_k)
        if strategy in ("us", "replay"):
            row = pseudo.x_row_bytes(e.x_dense, C, k) + p_row
        elif strategy == "prior":  # our own rows go out, CPMs come back
            row = pseudo.x_row_bytes(e.x_dense, C, k) + p_row
        else:
            row = pseudo.khot_row_bytes(k, C) + p_row
        classes = own_classes if strategy == "prior" else teacher_classes
        fit = int(left // max(1, row * classes))
        if fit >= 1:
            return min(n, fit), enc
    return 1, "topk"  # nothing fits: ask for the least and let the window decide
