"""Teacher robot: a black-box place classifier answering queries and query programs."""

from __future__ import annotations

import os
import signal

from agents.experience import LazySessions
from agents.learning.ccl.encounter import LocalTeacher
from agents.learning.ccl.experiment import build_teacher
from agents.learning.ccl.registry import get_strategy
from agents.learning.ccl.wire import WireEncoding
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import keys
from protocol import messages as m
from protocol.ccl import CPM_QUERY, PROGRAM_QUERY, CpmQuery, ProgramQuery
from protocol.envelope import Envelope, ProtocolError


class TeacherRobot(Robot):
    """Trains on K classes of its own session at start-up; answers, never exposes weights.

    It keeps its training set as the replay buffer that only the declared oracle programs
    (Replay, Mixup) read (paper Sec. IV-B); every other program sees only the black box.
    Its endpoints are the encounter's teacher port (LocalTeacher) served over the bus.
    """

    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.exp_cfg = c.learning.experiment_config()
        # strategy="replay": keep the buffer, so one teacher serves every strategy of a sweep.
        self.state = build_teacher(LazySessions(world), c.index, c.scenario, world.num_classes,
                                   seed=c.seed, strategy="replay", cfg=self.exp_cfg)
        self.port = LocalTeacher(self.state)
        self.log(f"trained on {len(self.state.replay_y)} frames of {c.session}, "
                 f"classes {self.state.classes.tolist()}")

    def endpoints(self) -> None:
        # Inline: between queries a teacher only waits, and its handlers never query anyone,
        # so they may run on the transport's thread (Bus.serve; one hand-off less per query).
        self.bus.serve(keys.CLASSES, self.classes, {m.CLASSES_QUERY}, inline=True)
        self.bus.serve(keys.CPM, self.cpm, {CPM_QUERY}, inline=True)
        self.bus.serve(keys.PROGRAM, self.program, {PROGRAM_QUERY}, inline=True)

    def classes(self, env: Envelope, body: m.Body) -> m.Body:
        return self.port.classes()

    def cpm(self, env: Envelope, body: m.Body) -> m.Body:
        if not isinstance(body, CpmQuery):  # the bus accepts only cpm.query here
            raise ProtocolError("unexpected_kind", f"cpm endpoint got {type(body).__name__}")
        try:
            return self.port.cpm(body.queries, WireEncoding(p=body.p_enc, p_k=body.p_k))
        except ValueError as e:
            raise ProtocolError("invalid_body", f"queries: {e}") from None

    def program(self, env: Envelope, body: m.Body) -> m.Body:
        if not isinstance(body, ProgramQuery):  # the bus accepts only program.query here
            raise ProtocolError("unexpected_kind", f"program endpoint got {type(body).__name__}")
        if self.cfg.params.get("kill_on_program_stage") == env.stage:
            # An injected fault (scenario [[faults]] kill, mid_transfer): die for real, with
            # the query received and its answer never sent.
            self.log(f"fault: SIGKILL on receiving the stage-{env.stage} program")
            os.kill(os.getpid(), signal.SIGKILL)
        try:
            enc = WireEncoding(x_dense=body.x_dense, p=body.p_enc, p_k=body.p_k)
            strategy = get_strategy(body.request.strategy)
            if strategy.student_side:
                raise ValueError(f"{strategy.name!r} is student-side: send cpm queries")
            return self.port.program(body.request, enc)
        except (TypeError, ValueError) as e:
            raise ProtocolError("rejected", f"program request: {e}") from None
