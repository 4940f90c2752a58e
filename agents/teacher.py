"""Teacher robot: a black-box place classifier answering queries and query programs."""

from __future__ import annotations

import os
import signal

from agents.experience import LazySessions
from agents.learning.ccl.experiment import build_teacher
from agents.robot import Robot
from agents.teacher_endpoints import PROGRAM_SHARE, TeacherEndpoints, advertised
from bus_sim.world import World, WorldConfig
from protocol.envelope import Envelope
from protocol.status import StrategyInfo


class TeacherRobot(Robot):
    """Trains on K classes of its own session at start-up; answers, never exposes weights.

    It keeps its training set as the replay buffer that only the declared oracle programs
    (Replay, Mixup) read (paper Sec. IV-B); every other program sees only the black box.
    Its endpoints (agents.teacher_endpoints) serve the encounter's teacher port over the bus.
    """

    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.exp_cfg = c.learning.experiment_config()
        # strategy="replay": keep the buffer, so one teacher serves every strategy of a sweep.
        self.state = build_teacher(LazySessions(world), c.index, c.scenario, world.num_classes,
                                   seed=c.seed, strategy="replay", cfg=self.exp_cfg)
        self.teaching = TeacherEndpoints(lambda: self.state, before_program=self._fault,
                                         deadline_s=c.timeouts.query_s * PROGRAM_SHARE)
        self.log(f"trained on {len(self.state.replay_y)} frames of {c.session}, "
                 f"classes {self.state.classes.tolist()}")

    def endpoints(self) -> None:
        # Inline: between queries a teacher only waits, and its handlers never query anyone,
        # so they may run on the transport's thread (Bus.serve; one hand-off less per query).
        self.teaching.serve(self.bus, inline=True)

    def strategies(self) -> list[StrategyInfo]:
        return advertised()

    def _fault(self, env: Envelope) -> None:
        if self.cfg.params.get("kill_on_program_stage") == env.stage:
            # An injected fault (scenario [[faults]] kill, mid_transfer): die for real, with
            # the query received and its answer never sent.
            self.log(f"fault: SIGKILL on receiving the stage-{env.stage} program")
            os.kill(os.getpid(), signal.SIGKILL)
