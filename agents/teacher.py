"""Teacher robot: a black-box place classifier answering queries and query programs."""

from __future__ import annotations

import os
import signal

from agents.experience import LazySessions
from agents.learning.ccl.experiment import build_teacher
from agents.learning.ccl.pipeline import teacher_answer, teacher_serve
from agents.learning.ccl.registry import get_strategy
from agents.learning.ccl.wire import WireEncoding
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import keys
from protocol import messages as m
from protocol.ccl import (
    CPM_QUERY,
    PROGRAM_QUERY,
    CpmQuery,
    CpmReply,
    ProgramQuery,
    PseudoReply,
    from_plain,
    to_plain,
)
from protocol.envelope import Envelope, ProtocolError


class Teacher(Robot):
    """Trains on K classes of its own session at start-up; answers, never exposes weights.

    It keeps its training set as the replay buffer that only the declared oracle programs
    (Replay, Mixup) read (paper Sec. IV-B); every other program sees only the black box.
    """

    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.exp_cfg = c.learning.experiment_config()
        # strategy="replay": keep the buffer, so one teacher serves every strategy of a sweep.
        self.state = build_teacher(LazySessions(world), c.index, c.scenario, world.num_classes,
                                   seed=c.seed, strategy="replay", cfg=self.exp_cfg)
        self.log(f"trained on {len(self.state.replay_y)} frames of {c.session}, "
                 f"classes {self.state.classes.tolist()}")

    def endpoints(self) -> None:
        self.bus.serve(keys.CLASSES, self.classes, {m.CLASSES_QUERY})
        self.bus.serve(keys.CPM, self.cpm, {CPM_QUERY})
        self.bus.serve(keys.PROGRAM, self.program, {PROGRAM_QUERY})

    def classes(self, env: Envelope, body: m.Body) -> m.Body:
        return m.ClassesReply(classes=self.state.classes.tolist(),
                              num_classes=self.state.num_classes)

    def cpm(self, env: Envelope, body: m.Body) -> m.Body:
        assert isinstance(body, CpmQuery)
        enc = WireEncoding(p=body.p_enc, p_k=body.p_k)
        try:
            reply = teacher_answer(self.state, to_plain(body.queries), enc)
        except ValueError as e:
            raise ProtocolError("invalid_body", f"queries: {e}") from None
        return from_plain(CpmReply, reply)

    def program(self, env: Envelope, body: m.Body) -> m.Body:
        assert isinstance(body, ProgramQuery)
        if self.cfg.params.get("kill_on_program_stage") == env.stage:
            # An injected fault (scenario [[faults]] kill, mid_transfer): die for real, with
            # the query received and its answer never sent.
            self.log(f"fault: SIGKILL on receiving the stage-{env.stage} program")
            os.kill(os.getpid(), signal.SIGKILL)
        try:
            enc = WireEncoding(x_dense=body.x_dense, p=body.p_enc, p_k=body.p_k)
            strategy = get_strategy(str(body.request.get("strategy", "")))
            if strategy.student_side:
                raise ValueError(f"{strategy.name!r} is student-side: send cpm queries")
            reply = teacher_serve(self.state, dict(body.request), enc)
        except (TypeError, ValueError) as e:
            raise ProtocolError("rejected", f"program request: {e}") from None
        return from_plain(PseudoReply, reply)
