"""Student robot: learns its own session, then from each teacher it meets (paper Sec. III)."""

from __future__ import annotations

import numpy as np

from agents.experience import derive_seed, experience
from agents.learning.ccl.base import ProgramRequest, PseudoSet, TeacherState, restricted_argmax
from agents.learning.ccl.prior import assemble, make_queries
from agents.learning.ccl.registry import get_strategy, run_program
from agents.learning.mlp import MLP, TrainConfig, distill, evaluate, train_supervised
from agents.robot import Robot
from bus_sim.world import World, WorldConfig
from protocol import arrays as A
from protocol import keys, pseudo
from protocol import messages as m
from protocol.ccl import ProgramQuery, PseudoBlock, PseudoReply
from protocol.envelope import Envelope, ProtocolError

K_RANKS = 10  # paper Sec. V-A (7): sparse k-hot RRF with k = 10


class Student(Robot):
    def setup(self) -> None:
        c = self.cfg
        world = World(WorldConfig.model_validate(c.world), seed=c.seed)
        self.exp = experience(world, c.session, c.learning.classes_per_robot, seed=c.seed,
                              scenario=c.scenario, index=c.index)
        self.num_classes = self.exp.num_classes
        self.test_X, self.test_y = world.features(world.test_date)
        self.train_cfg = TrainConfig(hidden=c.learning.hidden)
        self.model: MLP = train_supervised(
            self.exp.X, self.exp.y, self.num_classes,
            seed=derive_seed(c.seed, c.scenario, c.index, 1), config=self.train_cfg)
        self.known = set(self.exp.classes.tolist())
        self.log(f"trained on {self.exp.X.shape[0]} frames of {c.session}, "
                 f"classes {sorted(self.known)}")

    def control_kinds(self) -> set[str]:
        return super().control_kinds() | {m.EVALUATE, m.ENCOUNTER}

    def control(self, env: Envelope, body: m.Body) -> m.Body:
        if isinstance(body, m.Evaluate):
            return self._report(body.stage, "", 0)
        if isinstance(body, m.Encounter):
            return self._encounter(body)
        return super().control(env, body)

    def _report(self, stage: int, teacher: str, pseudo_samples: int) -> m.StageReport:
        acc, macro = evaluate(self.model, self.test_X, self.test_y)
        return m.StageReport(stage=stage, teacher=teacher, accuracy=float(acc),
                             macro_accuracy=float(macro), pseudo_samples=pseudo_samples,
                             known_classes=sorted(self.known))

    def _encounter(self, e: m.Encounter) -> m.StageReport:
        """M_{s} = L-bar( I(M_{s-1}) U I*(teacher) )  (paper eq. for multi-robot CCL)."""
        c = self.cfg
        try:
            strategy = get_strategy(e.strategy)
        except ValueError as err:
            raise ProtocolError("rejected", str(err)) from None
        self.bus.stage = e.stage
        q = c.timeouts.query_s
        _, cls = self.bus.request(e.teacher, keys.CLASSES, m.ClassesQuery(), timeout=q)
        assert isinstance(cls, m.ClassesReply)
        if cls.num_classes != self.num_classes:
            raise ProtocolError("rejected", f"{e.teacher} has {cls.num_classes} classes, "
                                f"we have {self.num_classes}")
        teacher_classes = np.asarray(sorted(cls.classes), np.int64)
        seed = derive_seed(c.seed, c.scenario, e.stage, 7)
        if strategy.student_side:  # Prior: our own samples are the queries (oracle)
            X, _ = make_queries(self.exp.X, self.exp.y, e.n, seed=seed)
            _, rep = self.bus.request(e.teacher, keys.CPM, m.CpmQuery(x=A.pack(X)), timeout=q)
            assert isinstance(rep, m.CpmReply)
            P = _valid_cpm(rep, X.shape[0], self.num_classes)
            from_teacher = assemble(X, P, teacher_classes, self.num_classes)
        else:
            req = ProgramRequest(strategy=e.strategy, n=e.n, k=K_RANKS, seed=seed,
                                 student_classes=tuple(sorted(self.known)))
            _, rep = self.bus.request(e.teacher, keys.PROGRAM,
                                      ProgramQuery(request=req.to_dict(), p_enc=e.p_enc,
                                                   dense_enc=e.dense_enc, p_k=e.p_k),
                                      timeout=q)
            assert isinstance(rep, PseudoReply)
            from_teacher = _pseudo_set(rep, teacher_classes, self.num_classes)
        # I(M): rebuild pseudo-samples from ourselves for the classes only we know.
        own_only = np.asarray(sorted(self.known - set(teacher_classes.tolist())), np.int64)
        train = from_teacher
        if own_only.size:
            train = self._self_samples(own_only, e, seed).concat(from_teacher)
        self.model = distill(train.X(), train.P, self.num_classes,
                             seed=derive_seed(c.seed, c.scenario, e.stage, 11),
                             config=self.train_cfg)
        self.known |= set(teacher_classes.tolist())
        return self._report(e.stage, e.teacher, from_teacher.n)

    def _self_samples(self, classes: np.ndarray, e: m.Encounter, seed: int) -> PseudoSet:
        """I(M) with the same strategy, the student's own model as the black box.

        Oracle strategies may use what the student still holds: its own training frames.
        Prior's queries are those frames, so for I(M) it replays them.
        """
        name = "replay" if e.strategy == "prior" else e.strategy
        me = TeacherState(model=self.model, classes=classes, num_classes=self.num_classes,
                          replay_X=self.exp.X[np.isin(self.exp.y, classes)],
                          replay_y=self.exp.y[np.isin(self.exp.y, classes)])
        req = ProgramRequest(strategy=name, n=e.n, k=K_RANKS,
                             seed=derive_seed(seed, 13), student_classes=tuple(sorted(self.known)))
        return run_program(req, me)


def _valid_cpm(rep: m.CpmReply, rows: int, num_classes: int) -> np.ndarray:
    try:
        P = A.unpack(rep.p).astype(np.float32)
    except ValueError as err:
        raise ProtocolError("invalid_body", f"teacher CPMs: {err}") from None
    if P.shape != (rows, num_classes) or (P < 0).any():
        raise ProtocolError("invalid_body", f"teacher CPMs have shape {P.shape}")
    return P / P.sum(axis=1, keepdims=True)


def _decode(block: PseudoBlock | None, C: int, x_width: int) -> tuple[np.ndarray, np.ndarray]:
    if block is None:
        return np.zeros((0, x_width), np.float32), np.zeros((0, C), np.float32)
    if block.C != C:
        raise ProtocolError("invalid_body", f"pseudo-samples over {block.C} classes, not {C}")
    try:
        return pseudo.decode_pseudo(block.as_dict())
    except ValueError as err:
        raise ProtocolError("invalid_body", f"pseudo-samples: {err}") from None


def _pseudo_set(rep: PseudoReply, teacher_classes: np.ndarray, C: int) -> PseudoSet:
    xk, pk = _decode(rep.khot, C, K_RANKS)
    xd, pd = _decode(rep.dense, C, C)
    P = np.concatenate([pk, pd]).astype(np.float32)
    labels = restricted_argmax(P, teacher_classes) if P.shape[0] else np.zeros(0, np.int64)
    return PseudoSet(C, xk.astype(np.int64), xd.astype(np.float32), P, labels.astype(np.int64),
                     {int(k): int(v) for k, v in rep.shortfall.items()}, rep.queries)
