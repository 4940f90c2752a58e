"""What a living-fleet robot (agents/peer.py) is told: its drive, its radio, its policy."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from agents.peer_policy import POLICIES


class RadioLink(BaseModel):
    """The link of every encounter (protocol.messages.Link without its window, which is the
    time the two robots stay in range, and without its seed, drawn per exchange)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    bandwidth_bps: float = Field(250_000.0, ge=0, le=1e12, description="bit/s; 0 = unlimited")
    latency_s: float = Field(0.02, ge=0, le=60, description="per message, one way")
    loss: float = Field(0.0, ge=0, lt=1, description="probability a message is lost")
    retries: int = Field(3, ge=0, le=100, description="re-sends of a lost exchange")
    backoff_s: float = Field(0.5, ge=0, le=60, description="wait before retry k: b * 2^(k-1)")


class EncounterParams(BaseModel):
    """What every robot of a living fleet is told alike (the scenario's [fleet] table): its
    radio, the clock's step, the encounter policy and what it asks for at an encounter."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    range_m: float = Field(50.0, gt=0, le=10_000, description="radio range")
    tick_s: float = Field(5.0, gt=0, le=600, description="virtual seconds per clock tick")
    policy: str = Field("novelty", description="encounter policy (agents.peer_policy): "
                        "traveller, gossip, novelty, or an installed policy plugin")
    traveller: str = Field("r00", description="traveller policy: the one robot that learns")
    strategy: str = Field("boundary", description="membership-inference query strategy")
    n: int = Field(10, ge=1, le=10_000, description="pseudo-samples per class asked for")
    p_enc: Literal["f32", "f16", "topk"] = "f16"
    x_dense: Literal["f32", "f16"] = "f16"
    p_k: int = Field(10, ge=1, le=4096)
    budget_aware: bool = Field(True, description="fit N and the encoding to the predicted "
                               "time in range")
    max_window_s: float = Field(120.0, gt=0, le=1e6, description="cap of a predicted window")
    link: RadioLink = Field(default_factory=RadioLink)
    # How a robot keeps what it learns (docs/fleet.md, "Keeping what it learns").
    learner: Literal["memory", "paper"] = Field(
        "memory", description="memory: distil from a bounded per-class memory with "
        "provenance; paper: I(M) U I*(teacher), I(M) rebuilt from the model (Sec. V-A (5))")
    memory_per_class: int = Field(40, ge=1, le=10_000, description="learner memory: samples "
                                  "kept per class (own rows and received ones, each)")
    anchor: bool = Field(True, description="learner memory: the robot's own labelled rows are "
                         "in every distillation")
    provenance: bool = Field(True, description="learner memory: take a class only from a "
                             "robot that knows it through fewer hops (topped up by as few)")
    reask_s: float = Field(0.0, ge=0, le=1e7, description="a robot asks the same peer again "
                           "only this long (virtual s) after it last asked it; 0: once per "
                           "encounter")
    # How robots find each other (docs/fleet.md, "Poses on spatial keys"): both give the
    # same encounters; spatial costs what the neighbourhood holds, all what the fleet holds.
    discovery: Literal["spatial", "all"] = Field(
        "spatial", description="spatial: poses on the keys of grid cells, each robot hears and "
        "waits for the cells its radio disc touches; all: every robot hears every robot's "
        "pose each tick")
    cells_per_range: int = Field(3, ge=1, le=8, description="spatial discovery: grid cells per "
                                 "range_m (the key's cell side is range_m / this)")

    @field_validator("policy")
    @classmethod
    def _known_policy(cls, v: str) -> str:
        if not POLICIES.has(v):
            raise ValueError(POLICIES.unknown(v))
        return v


class PeerParams(EncounterParams):
    """A peer robot's part of the scenario (RobotConfig.params): the fleet's shared
    parameters and its place on its session."""

    replica: int = Field(0, ge=0, le=1024, description="q-th robot on its session (from 0)")
    replicas: int = Field(1, ge=1, le=1024, description="robots sharing its session: the q-th "
                          "starts q/replicas into it")
