"""The small synthetic CCL world the in-process engine tests share: |C| = 16, 25 dated sessions."""

from __future__ import annotations

import numpy as np

from agents.learning.ccl.experiment import ExperimentConfig
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.mlp import TrainConfig

C = 16
CFG = ExperimentConfig(k_classes=4, train=TrainConfig(hidden=32, steps=30, min_epochs=2),
                       distill_steps=30)


def synthetic_by_date() -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], tuple]:
    """25 synthetic sessions keyed by a made-up date, and the test session."""
    sessions, test = synthetic_sessions(C, 25, 6, seed=2)
    by_date = {f"2012-{i // 28 + 1:02d}-{i % 28 + 1:02d}": s for i, s in enumerate(sessions)}
    return by_date, test
