"""The black-box teachers that label a DSI node's frames (Appendix A, knowledge distillation).

`labels = "teacher"`: one ridge classifier fit on one training session, on the S2 classes;
it answers P(y|x) = softmax(x W_t / T) from the node's own descriptors. `labels =
"ccl_teacher"`: the CCL teachers of the paper's body — the MLP a CCL TeacherRobot trains on K
classes of its session (agents.learning.ccl.experiment.build_teacher, the same model, same
seeds) — answer with their class probability maps over the grid classes, from the frame's
scene embedding; node k asks teacher 1 + (k mod 3) of CCL scenario `ccl_scenario`. Either way
the node sees P only, and admits a frame if H(P) < tau. The CCL teachers need torch, so a
node imports it only in that mode.
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np

from agents.dsi_config import DsiConfig
from bus_sim.world import World

from .labels import softmax
from .splits import cut_session
from .statistics import Statistics


class Labeller(Protocol):
    def probs(self, date: str, frames: np.ndarray, X: np.ndarray) -> np.ndarray:
        """P(y|x) [n, C] of the session's training frames `frames` (descriptors X)."""


def num_classes(world: World, d: DsiConfig) -> int:
    """C of the statistics: the grid's classes when CCL teachers label (or grid_truth), else the
    S2 Pattern's."""
    return world.num_classes if grid_classes(d) else world.s2_num_classes(d.pattern)


def grid_classes(d: DsiConfig) -> bool:
    """The statistics live in the grid's class space (the CCL teachers')."""
    return d.labels in ("ccl_teacher", "grid_truth")


def class_labels(world: World, date: str, d: DsiConfig) -> np.ndarray:
    """Ground-truth class of every frame of a session, in the statistics' class space."""
    if grid_classes(d):
        return world.session(date).label.astype(np.int64)
    return world.s2_labels(date, d.pattern).astype(np.int64)


class RidgeTeacher:
    """A ridge classifier fit on one training session; it answers P(y|x) = softmax(x W_t / T)
    and nothing else."""

    def __init__(self, world: World, dsi_cfg: DsiConfig, seed: int) -> None:
        i = dsi_cfg.teacher_session
        date = world.training_dates[i]
        X = world.descriptors(date, dsi_cfg.backbone)
        y = class_labels(world, date, dsi_cfg)
        tr, _ = cut_session(X.shape[0], i, seed=seed,
                            train_per_session=dsi_cfg.train_per_session,
                            test_per_session=dsi_cfg.test_per_session)
        s = Statistics(X.shape[1], num_classes(world, dsi_cfg))
        s.update(X[tr], y[tr])
        self._W = s.solve(dsi_cfg.lam)
        self.temperature = dsi_cfg.temperature

    def probs(self, date: str, frames: np.ndarray, X: np.ndarray) -> np.ndarray:
        return softmax(X.astype(np.float64) @ self._W, self.temperature)


class CclTeacher:
    """CCL teacher `teacher_id` (1..3) of scenario `scenario`, as the TeacherRobot trains it
    (`cfg` = the scenario's [learning] as an ExperimentConfig); queried with the frames' model
    inputs (the RRF of their scene embedding)."""

    def __init__(self, world: World, cfg: object, seed: int, scenario: int,
                 teacher_id: int) -> None:
        import torch

        from agents.experience import LazySessions
        from agents.learning.ccl.experiment import build_teacher

        torch.set_num_threads(1)  # one thread of compute per robot
        self.world, self.cfg = world, cfg
        self.state = build_teacher(LazySessions(world), teacher_id, scenario,
                                   world.num_classes, seed=seed, strategy="us",
                                   cfg=cfg)  # type: ignore[arg-type]

    def probs(self, date: str, frames: np.ndarray, X: np.ndarray) -> np.ndarray:
        from agents.learning.ccl.config import model_inputs

        inputs = model_inputs(self.world.features(date)[0][frames], self.cfg)
        P = np.asarray(self.state.query(inputs), np.float64)
        return P / P.sum(axis=1, keepdims=True)  # float32 softmax rows, renormalised


def ccl_teacher_id(node_index: int) -> int:
    return 1 + node_index % 3


@functools.lru_cache(maxsize=8)
def _ccl(world: World, cfg: object, seed: int, scenario: int, tid: int) -> CclTeacher:
    return CclTeacher(world, cfg, seed, scenario, tid)


def labeller(world: World, d: DsiConfig, seed: int, node_index: int,
             ccl_cfg: object = None) -> Labeller | None:
    """The teacher of node `node_index` (None: ground-truth labels). `ccl_cfg`: the run's
    [learning] as an ExperimentConfig (CCL teachers only). CCL teachers are trained once per
    process and shared (the supervisor's reference uses all three)."""
    if d.labels in ("truth", "grid_truth"):
        return None
    if d.labels == "teacher":
        return RidgeTeacher(world, d, seed)
    if ccl_cfg is None:
        raise ValueError("labels = 'ccl_teacher' needs the run's learning configuration")
    return _ccl(world, ccl_cfg, seed, d.ccl_scenario, ccl_teacher_id(node_index))
