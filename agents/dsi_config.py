"""The scenario's [dsi] table as the DSI robots read it (paper Appendix A)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class DsiConfig(BaseModel):
    """DSI nodes accumulate sufficient statistics; an aggregator (or every peer) sums, solves W.

    Session i of the first `sessions` training sessions (date order) goes to node i mod nodes.
    """

    model_config = ConfigDict(extra="forbid")

    nodes: int = Field(3, ge=1, le=64, description="DSI node processes sharing the sessions")
    topology: Literal["star", "p2p"] = Field(
        "star", description="star: nodes send to an aggregator; p2p: nodes fetch each other's")
    sessions: int = Field(25, ge=1, le=25, description="first N training sessions, date order")
    backbone: Literal["netvlad", "anyloc", "mixvpr"] = Field(
        "netvlad", description="simulated descriptor the fleet uses")
    pattern: int = Field(1, ge=1, le=32, description="S2 Pattern whose classes are learned")
    lam: float = Field(1.0, gt=0, le=1e6, description="ridge lambda, added once at solve time")
    train_per_session: int = Field(200, ge=1, le=100_000, description="train frames drawn")
    test_per_session: int = Field(80, ge=1, le=100_000, description="test frames drawn")
    labels: Literal["truth", "teacher"] = Field(
        "truth", description="truth: one-hot labels; teacher: a teacher's soft labels")
    tau: float | None = Field(None, gt=0, le=1e3, description="entropy filter H(P) < tau (teacher)")
    teacher_session: int = Field(
        0, ge=0, le=24, description="training session the teacher's ridge model is fit on")
    temperature: float = Field(0.05, gt=0, le=100, description="teacher softmax temperature")
    allow_raw: bool = Field(True, description="send raw X, Y while smaller than dense sums")
    eval_every: int = Field(
        0, ge=0, le=25, description="also adopt W and evaluate after every k-th session")
    check_psd: bool = Field(True, description="aggregator: PSD test of every dense message")
    w_rtol: float = Field(1e-9, gt=0, le=1e-3, description="fleet W vs centralised W bound")
    table: bool = Field(False, description="also compute the learners' table (in-process)")
    table_backbones: list[Literal["netvlad", "anyloc", "mixvpr"]] = Field(
        default_factory=lambda: ["netvlad", "anyloc", "mixvpr"], min_length=1)
    table_descriptor_dim: int = Field(
        4096, ge=16, le=16384, description="descriptor_dim of the table's world")

    @model_validator(mode="after")
    def _consistent(self) -> DsiConfig:
        if self.nodes > self.sessions:
            raise ValueError(f"nodes ({self.nodes}) must not exceed sessions ({self.sessions}): "
                             "every node needs at least one session")
        if self.tau is not None and self.labels != "teacher":
            raise ValueError("tau filters teacher labels: set labels = 'teacher'")
        if len(set(self.table_backbones)) != len(self.table_backbones):
            raise ValueError("table_backbones repeat")
        return self

    def assignment(self) -> dict[int, int]:
        """session index -> node index (round robin in date order)."""
        return {i: i % self.nodes for i in range(self.sessions)}
