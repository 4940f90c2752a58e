"""Per-stage reference levels of a CCL sweep: the coverage ceiling and joint supervised accuracy.

After stage s the student knows the classes of models 0..s (its own K and each teacher's K).
  * coverage ceiling: the share of test frames whose class is known — no student that predicts
    only known classes can beat it;
  * joint supervised accuracy: one MLP trained with labels on the pooled training data of
    models 0..s (exactly the samples those robots experienced), the robots' own model and
    training settings — what CCL would reach if the teachers handed over their data.
Both are oracle references computed in-process (they break the fleet's locality on purpose).
"""

from __future__ import annotations

import numpy as np

from agents.config import LearningConfig
from bus_sim.world import World, WorldConfig


def stage_references(world_cfg: WorldConfig, learning: LearningConfig, seed: int,
                     scenarios: list[int], teachers: int = 3) -> dict[str, list[dict]]:
    """{str(j): [{stage, known, coverage, joint_accuracy, joint_macro}, ...] for stages 0..T}."""
    from agents.experience import LazySessions
    from agents.learning.ccl.config import derive_seed, model_inputs
    from agents.learning.ccl.experiment import model_data
    from agents.learning.mlp import evaluate, train_supervised

    world = World(world_cfg, seed=seed)
    cfg = learning.experiment_config()
    sessions = LazySessions(world)
    Xt, yt = world.features(world.test_date)
    Xt, yt = model_inputs(Xt, cfg), np.asarray(yt, np.int64)
    out: dict[str, list[dict]] = {}
    for j in scenarios:
        parts = [model_data(sessions, i, j, seed=seed, cfg=cfg) for i in range(teachers + 1)]
        rows = []
        for s in range(teachers + 1):
            known = np.unique(np.concatenate([p[0] for p in parts[: s + 1]]))
            X = np.concatenate([p[1] for p in parts[: s + 1]])
            y = np.concatenate([p[2] for p in parts[: s + 1]]).astype(np.int64)
            model = train_supervised(X, y, world.num_classes,
                                     seed=derive_seed(seed, 98 - j, s, "train"),
                                     config=cfg.train)
            acc, macro = evaluate(model, Xt, yt)
            rows.append({"stage": s, "known": int(known.size),
                         "coverage": float(np.isin(yt, known).mean()),
                         "joint_accuracy": float(acc), "joint_macro": float(macro)})
        out[str(j)] = rows
    return out
