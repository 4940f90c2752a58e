"""The configuration one robot process receives from the supervisor (validated on read)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Role = Literal["student", "teacher", "dsi", "aggregator", "peer"]


MAX_WAIT_S = 86_400.0  # a day: longer waits are typos (and overflow some timers)


class Timeouts(BaseModel):
    model_config = ConfigDict(extra="forbid")

    ready_s: float = Field(300.0, gt=0, le=MAX_WAIT_S,
                           description="robots must be alive within this")
    query_s: float = Field(60.0, gt=0, le=MAX_WAIT_S, description="one robot-to-robot query")
    stage_s: float = Field(900.0, gt=0, le=MAX_WAIT_S,
                           description="one supervisor -> student stage")
    shutdown_s: float = Field(5.0, gt=0, le=MAX_WAIT_S,
                              description="grace period before SIGKILL")


class LearningConfig(BaseModel):
    """What a robot learns and how (the paper's defaults, Sec. V-A); see docs/ccl.md."""

    model_config = ConfigDict(extra="forbid")

    classes_per_robot: int = Field(10, ge=1, le=1000, description="K random classes")
    hidden: int = Field(4096, ge=8, le=65536, description="MLP hidden units")
    input_repr: Literal["rrf", "cpm"] = Field("rrf", description="model input: k-hot RRF or CPM")
    rr_k: int = Field(10, ge=1, le=1000, description="k of the sparse k-hot RRF")
    oversample: int = Field(4, ge=1, le=1000, description="Entropy/Boundary candidates per kept")
    r: int = Field(1, ge=0, le=1000, description="Mixup: replay samples per class (R)")
    base: Literal["rr", "entropy"] = Field("rr", description="Mixup: strategy of the N - R")
    mix: float = Field(0.5, ge=0.0, le=1.0, description="Boundary: share of student classes")
    distill_steps: int = Field(100, ge=1, le=1_000_000,
                               description="the student's distillation: optimiser steps (at least)")

    def experiment_config(self):  # -> agents.learning.ccl.config.ExperimentConfig
        from agents.learning.ccl.config import ExperimentConfig
        from agents.learning.mlp import TrainConfig

        return ExperimentConfig(k_classes=self.classes_per_robot, rr_k=self.rr_k,
                                input_repr=self.input_repr, oversample=self.oversample,
                                r=self.r, base=self.base, mix=self.mix,
                                train=TrainConfig(hidden=self.hidden),
                                distill_steps=self.distill_steps)


class RobotConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    run: str
    robot: str
    role: Role
    index: int = Field(ge=0, description="model id i of the paper: 0 = student, 1..3 teachers")
    hub: str
    out_dir: str
    seed: int
    session: str = Field(description="the NCLT date this robot experienced")
    scenario: int = Field(0, ge=0, description="j of the paper's protocol (Sec. V-A)")
    world: dict[str, Any] = Field(default_factory=dict)
    learning: LearningConfig = Field(default_factory=LearningConfig)
    timeouts: Timeouts = Field(default_factory=Timeouts)
    parent_pid: int = 0
    params: dict[str, Any] = Field(default_factory=dict, description="role-specific settings")
    service: bool = Field(False, description="started alone (`fleet robot`): no supervisor "
                          "to die with; serves until control.shutdown or a signal")
    members: list[str] = Field(default_factory=list, description="the run's robots and "
                               "supervisor identities; others are kept out of the books")
    tls_ca: str = Field("", description="root CA file that verifies a tls/ hub")

    @classmethod
    def load(cls, path: str | Path) -> RobotConfig:
        return cls.model_validate(json.loads(Path(path).read_text()))

    def plan_digest(self) -> str:
        """blake2b-128 of what makes this robot this robot in its run (id, role, session,
        seed, world, learning, timeouts, params): two robots with the same digest send the
        same messages. Where it connects, logs and who started it are left out."""
        plan = self.model_dump(mode="json", exclude=PLACEMENT)
        return hashlib.blake2b(json.dumps(plan, sort_keys=True).encode(),
                               digest_size=16).hexdigest()


# RobotConfig fields that say where and how a robot runs, not what it computes.
PLACEMENT = {"hub", "out_dir", "parent_pid", "service", "members", "tls_ca"}
