"""The CCL protocol's constants and seeds (paper Sec. V-A), shared by the engine and the robots."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from agents.learning.mlp import TrainConfig

from .features import to_rrf

SEED_ROLES = {"classes": 1, "train": 2, "program": 3, "distill": 4, "queries": 5}


@dataclass(frozen=True)
class ExperimentConfig:
    """Protocol constants (paper defaults) and program parameters."""

    k_classes: int = 10  # K place classes per model
    num_teachers: int = 3
    rr_k: int = 10  # k of the sparse k-hot RRF
    input_repr: str = "rrf"  # model inputs: "rrf" (k-hot RRF of the embedding CPM) or "cpm"
    oversample: int = 4  # Entropy / Boundary candidates per kept sample
    r: int = 1  # Mixup replay samples per class
    base: str = "rr"  # Mixup base strategy
    mix: float = 0.5  # Boundary: share of rank 2..k slots given to student classes
    train: TrainConfig = field(default_factory=TrainConfig)
    # The student's distillation budget: at least this many optimiser steps (and at least
    # train.min_epochs passes; None: train.steps); the stage-0 and teacher models keep
    # train.steps (docs/ccl.md, "The model").
    distill_steps: int | None = 100

    def __post_init__(self) -> None:
        if self.input_repr not in ("rrf", "cpm"):
            raise ValueError(f"input_repr must be 'rrf' or 'cpm', got {self.input_repr!r}")
        if self.k_classes < 1 or not 0 <= self.num_teachers <= 3:
            raise ValueError("k_classes must be >= 1 and num_teachers in 0..3")
        if self.distill_steps is not None and self.distill_steps < 1:
            raise ValueError(f"distill_steps must be >= 1, got {self.distill_steps}")

    @property
    def distill_train(self) -> TrainConfig:
        """The optimisation settings of the student's distillation L-bar."""
        if self.distill_steps is None:
            return self.train
        return replace(self.train, steps=self.distill_steps)


def derive_seed(seed: int, scenario: int, stage: int, role: str) -> int:
    """A 62-bit seed that depends only on (seed, scenario, stage-or-model id, role)."""
    if role not in SEED_ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {sorted(SEED_ROLES)}")
    s = np.random.SeedSequence([int(seed), int(scenario), int(stage), SEED_ROLES[role]])
    a, b = s.generate_state(2, np.uint32)
    return int((int(a) << 30) ^ int(b)) & ((1 << 62) - 1)


def session_index(model_id: int, scenario: int, num_sessions: int = 25) -> int:
    """Paper Sec. V-A (3): model i of scenario j trains on session (6i + j) mod 25."""
    return (6 * model_id + scenario) % num_sessions


def model_inputs(X: np.ndarray, cfg: ExperimentConfig) -> np.ndarray:
    """Model inputs from embedding CPMs: their k-hot RRF (paper Sec. V-A (7)) or the CPMs."""
    X = np.asarray(X, np.float32)
    return to_rrf(X, cfg.rr_k) if cfg.input_repr == "rrf" else X
