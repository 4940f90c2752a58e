"""Student robot: learns its own session, then from each teacher it meets (paper Sec. III)."""

from __future__ import annotations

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
from bus_sim.world import World, WorldConfig
from protocol import keys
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
        """M_s = L-bar( I(M_{s-1}) U I*(teacher) )  (paper Sec. III, multi-robot CCL)."""
        c, cfg = self.cfg, self.exp_cfg
        if e.strategy != self.strategy:
            raise ProtocolError("rejected", f"condition started for {self.strategy!r}, "
                                f"encounter asks {e.strategy!r}; evaluate first")
        self.bus.stage = e.stage
        q = c.timeouts.query_s
        led = self.bus.ledger
        before = led.sent["bytes"] + led.received["bytes"]
        _, cls = self.bus.request(e.teacher, keys.CLASSES, m.ClassesQuery(), timeout=q)
        assert isinstance(cls, m.ClassesReply)
        if cls.num_classes != self.num_classes:
            raise ProtocolError("rejected", f"{e.teacher} has {cls.num_classes} classes, "
                                f"we have {self.num_classes}")
        enc = WireEncoding(x_dense=e.x_dense, p=e.p_enc, p_k=e.p_k)
        student = self.student
        req = make_request("rr" if e.strategy == "prior" else e.strategy, e.n, student,
                           seed=derive_seed(c.seed, c.scenario, e.stage, "program"),
                           k=cfg.rr_k, oversample=cfg.oversample, r=cfg.r, base=cfg.base,
                           mix=cfg.mix)
        try:
            if e.strategy == "prior":  # oracle: our own samples are the queries
                X, qmsg = prior_queries(student, e.n, enc=enc,
                                        seed=derive_seed(c.seed, c.scenario, e.stage, "queries"))
                _, rep = self.bus.request(e.teacher, keys.CPM,
                                          CpmQuery(queries=from_plain(QueryBlock, qmsg),
                                                   p_enc=enc.p, p_k=enc.p_k), timeout=q)
                assert isinstance(rep, CpmReply)
                reply = to_plain(rep)
                pseudo, tc = prior_receive(X, reply, self.num_classes)
                sent, qbytes = len(reply["cpms"]["p"]), len(qmsg["x"])
                req = replace(req, strategy="prior")
            else:
                _, rep = self.bus.request(
                    e.teacher, keys.PROGRAM,
                    ProgramQuery(request=req.to_dict(), x_dense=enc.x_dense, p_enc=enc.p,
                                 p_k=enc.p_k), timeout=q)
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
        exchanged = led.sent["bytes"] + led.received["bytes"] - before
        return self._report(e.stage, e.teacher, pseudo_samples=pseudo.n, payload_bytes=sent,
                            message_bytes=exchanged,
                            query_bytes=qbytes, self_samples=res.self_pseudo.n,
                            teacher_queries=int(reply.get("queries", pseudo.n)))
