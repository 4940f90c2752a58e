"""Student robot: learns its own session, then from each teacher it meets (paper Sec. III)."""

from __future__ import annotations

import numpy as np

from agents.budget import fit_budget
from agents.bus_teacher import BusTeacher
from agents.experience import LazySessions
from agents.learning.ccl.config import derive_seed, model_inputs
from agents.learning.ccl.encounter import (
    BadAnswer,
    EncounterResult,
    EncounterSpec,
    TeacherMismatch,
    meet,
)
from agents.learning.ccl.experiment import build_student
from agents.learning.ccl.pipeline import StudentState
from agents.learning.ccl.registry import get_strategy
from agents.learning.ccl.wire import WireEncoding
from agents.learning.mlp import evaluate_retention
from agents.robot import Robot
from bus_sim.bus import BusUnavailable, RemoteError
from bus_sim.link import LinkSession, Lost, WindowClosed
from bus_sim.world import World, WorldConfig
from protocol import messages as m
from protocol.envelope import Envelope, ProtocolError


class StudentRobot(Robot):
    """Stage 0: supervised on K classes of its session; stage s: M_s = L-bar(I(M) U I*(T_s)).

    The encounter is the in-process engine's (agents.learning.ccl.encounter.meet), run
    against the teacher robot over the bus (BusTeacher), so a condition run through the
    fleet gives the engine's numbers.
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
        self._stage0_eval: tuple[object, tuple[float, float]] | None = None
        self.strategy = "rr"
        self.student = self._stage0("rr")
        self.original = self.student.known.copy()  # stage-0 classes: what retention measures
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
        acc, macro, kept = self._evaluate(stage)
        return m.stage_report(stage, teacher, float(acc), float(macro),
                              self.student.known.tolist(), retention=float(kept), **extra)

    def _evaluate(self, stage: int) -> tuple[float, float, float]:
        """Accuracy on the test session; the stage-0 model is the same object in every
        condition of a sweep (cached), so its accuracy is computed once."""
        model = self.student.model
        if stage == 0 and self._stage0_eval is not None and self._stage0_eval[0] is model:
            return self._stage0_eval[1]
        acc = evaluate_retention(model, self.test_X, self.test_y, self.original)
        if stage == 0:
            self._stage0_eval = (model, acc)
        return acc

    def _encounter(self, e: m.Encounter) -> m.StageReport:
        """M_s = L-bar( I(M_{s-1}) U I*(teacher) )  (paper Sec. III, multi-robot CCL).

        Over a simulated link (e.link) the student learns from what arrives before the
        window closes; if the teacher is gone, nothing arrives, or the teacher has not the
        strategy or its program fails, it keeps its model and reports the stage with the
        outcome named.
        """
        c = self.cfg
        if e.strategy != self.strategy:
            raise ProtocolError("rejected", f"condition started for {self.strategy!r}, "
                                f"encounter asks {e.strategy!r}; evaluate first")
        self.bus.stage = e.stage
        link = None
        if e.link is not None:
            try:
                link = LinkSession(e.link,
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
        except RemoteError as err:  # the teacher lacks the strategy, or its program failed
            if err.code not in m.PROGRAM_REFUSALS:
                raise
            result, outcome = None, f"{err.code}: {err.detail}"[:200]
        exchanged = led.sent["bytes"] + led.received["bytes"] - before
        if link is not None:
            extra["link"] = link.report()
        if result is None:  # nothing usable arrived: the model stays as it was
            return self._report(e.stage, e.teacher, pseudo_samples=0, message_bytes=exchanged,
                                outcome=outcome, **extra)
        return self._report(e.stage, e.teacher, pseudo_samples=result.pseudo_samples,
                            payload_bytes=result.payload_bytes, message_bytes=exchanged,
                            query_bytes=result.query_bytes, self_samples=result.self_samples,
                            teacher_queries=result.teacher_queries, outcome=outcome, **extra)

    def _learn_from(self, e: m.Encounter, link: LinkSession | None,
                    extra: dict) -> EncounterResult:
        c, cfg = self.cfg, self.exp_cfg
        teacher = BusTeacher(self.bus, e.teacher, timeout=c.timeouts.query_s, link=link,
                             duplicate=e.duplicate)
        fit = None
        if e.budget_aware and link is not None:
            def fit(n: int, p_enc: str, teacher_classes: int) -> tuple[int, str]:
                n, p_enc = fit_budget(link, e.strategy, n, p_enc, teacher_classes,
                                      len(self.student.known), self.num_classes, e, cfg.rr_k)
                extra.update(n_used=n, p_enc_used=p_enc)  # reported even if the window closes
                return n, p_enc
        spec = EncounterSpec(e.strategy, e.n, WireEncoding(x_dense=e.x_dense, p=e.p_enc,
                                                           p_k=e.p_k),
                             seed=c.seed, scenario=c.scenario, stage=e.stage)
        try:
            res = meet(self.student, teacher, spec, cfg, fit=fit)
        except TeacherMismatch as err:
            raise ProtocolError("rejected", f"{e.teacher}: {err}") from None
        except BadAnswer as err:  # the teacher's answer failed validation: learn nothing
            raise ProtocolError("invalid_body", f"answer of {e.teacher}: {err}") from None
        self.student = res.student
        return res

