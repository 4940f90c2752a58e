"""Teacher robot: a black-box place classifier answering class-probability-map queries."""

from __future__ import annotations

import numpy as np

from agents.experience import derive_seed, experience
from agents.learning.ccl.base import ProgramRequest, TeacherState
from agents.learning.ccl.prior import answer_queries
from agents.learning.ccl.registry import get_strategy, run_program
from agents.learning.mlp import TrainConfig, train_supervised
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import arrays as A
from protocol import keys, pseudo
from protocol import messages as m
from protocol.ccl import PROGRAM_QUERY, ProgramQuery, PseudoBlock, PseudoReply
from protocol.envelope import Envelope, ProtocolError


class Teacher(Robot):
    """Trains on its own session at start-up; exposes only answers, never weights or data.

    It keeps its training set as the replay buffer that only the declared oracle strategies
    (Replay, Mixup) may read (paper Sec. IV-B).
    """

    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        exp = experience(world, c.session, c.learning.classes_per_robot, seed=c.seed,
                         scenario=c.scenario, index=c.index)
        model = train_supervised(exp.X, exp.y, exp.num_classes,
                                 seed=derive_seed(c.seed, c.scenario, c.index, 1),
                                 config=TrainConfig(hidden=c.learning.hidden))
        self.state = TeacherState(model=model, classes=exp.classes, num_classes=exp.num_classes,
                                  replay_X=exp.X, replay_y=exp.y)
        self.log(f"trained on {exp.X.shape[0]} frames of {c.session}, "
                 f"classes {exp.classes.tolist()}")

    def endpoints(self) -> None:
        self.bus.serve(keys.CLASSES, self.classes, {m.CLASSES_QUERY})
        self.bus.serve(keys.CPM, self.cpm, {m.CPM_QUERY})
        self.bus.serve(keys.PROGRAM, self.program, {PROGRAM_QUERY})

    def classes(self, env: Envelope, body: m.Body) -> m.Body:
        return m.ClassesReply(classes=self.state.classes.tolist(),
                              num_classes=self.state.num_classes)

    def cpm(self, env: Envelope, body: m.Body) -> m.Body:
        assert isinstance(body, m.CpmQuery)
        try:
            P = answer_queries(self.state, A.unpack(body.x))
        except ValueError as e:
            raise ProtocolError("invalid_body", str(e)) from None
        return m.CpmReply(p=A.pack(P.astype(np.float32)))

    def program(self, env: Envelope, body: m.Body) -> m.Body:
        assert isinstance(body, ProgramQuery)
        try:
            req = ProgramRequest.from_dict(dict(body.request))
            strategy = get_strategy(req.strategy)
        except (TypeError, ValueError) as e:
            raise ProtocolError("invalid_body", f"bad program request: {e}") from None
        if strategy.student_side:
            raise ProtocolError("rejected", f"{req.strategy!r} is student-side; use cpm queries")
        ps = run_program(req, self.state)
        (p_kh, _), (p_de, _) = ps.split_rows()
        C = ps.num_classes
        khot = dense = None
        if ps.x_khot.shape[0]:
            khot = PseudoBlock(**pseudo.encode_pseudo(ps.x_khot, p_kh, num_classes=C,
                                                      x_enc="khot", p_enc=body.p_enc,
                                                      p_k=body.p_k))
        if ps.x_dense.shape[0]:
            dense = PseudoBlock(**pseudo.encode_pseudo(ps.x_dense, p_de, num_classes=C,
                                                       x_enc=body.dense_enc, p_enc=body.p_enc,
                                                       p_k=body.p_k))
        return PseudoReply(khot=khot, dense=dense,
                           shortfall={int(k): int(v) for k, v in ps.shortfall.items()},
                           queries=int(ps.queries))
