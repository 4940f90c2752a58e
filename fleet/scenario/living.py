"""The scenario's [living] table (a living fleet): its robots, radio, policy, time, events."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from agents.peer_config import EncounterParams
from fleet.scenario.ids import known_strategy

# A run's length in ticks is bounded (a week of virtual time at 1 s ticks): `tick_s = 1e-9`
# would plan 4 x 10^11 ticks, each a message to every robot.
MAX_TICKS = 1_000_000
MAX_ROBOTS = 256  # robots of one living fleet


class LivingEvent(BaseModel):
    """Something that happens to one robot at a virtual time."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    kind: Literal["kill", "join"] = Field(description="kill: SIGKILL it right after the tick "
                                          "is published; join: start it only then")
    robot: str = Field(description="robot id, r00 ... (see docs/fleet.md)")
    at_s: float = Field(ge=0, le=1e7, description="virtual time (the first tick at or after)")
    by: Literal["fleet", "outside"] = Field(
        "fleet", description="join: the fleet starts the robot (forked from the zygote), or "
        "someone else does (`fleet robot ... --connect`) and virtual time waits for it")

    @model_validator(mode="after")
    def _outside_joins_only(self) -> LivingEvent:
        if self.by == "outside" and self.kind != "join":
            raise ValueError(f"events: by = \"outside\" is for joins; a {self.kind} is the "
                             "fleet's own doing")
        return self


class LivingConfig(EncounterParams):
    """A living fleet (docs/fleet.md): `robots` robots drive their sessions for `duration_s`
    of virtual time and meet whoever comes within `range_m` (the encounter parameters are
    agents.peer_config.EncounterParams, told to every robot alike)."""

    robots: int = Field(8, ge=2, le=MAX_ROBOTS)
    duration_s: float = Field(1800.0, gt=0, le=1e7, description="virtual time simulated")
    real_time_factor: float = Field(0.0, ge=0, le=1e6, description="virtual seconds per wall "
                                    "second at most; 0 = as fast as the robots compute")
    zygote: bool = Field(True, description="fork robots from one process that built the world")
    events: list[LivingEvent] = Field(default_factory=list)

    @field_validator("strategy")
    @classmethod
    def _known_strategy(cls, v: str, info: ValidationInfo) -> str:
        return known_strategy(v, info.context)

    @model_validator(mode="after")
    def _robots_exist(self) -> LivingConfig:
        if self.duration_s / self.tick_s >= MAX_TICKS:
            raise ValueError(f"duration_s / tick_s = {self.duration_s / self.tick_s:.3g} ticks; "
                             f"at most {MAX_TICKS:,} (a longer tick_s or a shorter duration_s)")
        ids = set(robot_ids(self.robots))
        for e in self.events:
            if e.robot not in ids:
                raise ValueError(f"events: robot {e.robot!r} is not one of the fleet's "
                                 f"{min(ids)}..{max(ids)}")
        if self.policy == "traveller" and self.traveller not in ids:
            raise ValueError(f"traveller: {self.traveller!r} is not one of the fleet's "
                             f"{min(ids)}..{max(ids)}")
        joins = [e.robot for e in self.events if e.kind == "join"]
        if len(set(joins)) != len(joins):
            raise ValueError("a robot joins at most once")
        return self

    @property
    def ticks(self) -> int:
        """Ticks 0..ticks-1; the last is at (ticks - 1) * tick_s <= duration_s."""
        return int(self.duration_s // self.tick_s) + 1


def robot_ids(n: int) -> list[str]:
    """r00, r01, ... (as many digits as the largest id needs, at least two)."""
    width = max(2, len(str(n - 1)))
    return [f"r{i:0{width}d}" for i in range(n)]
