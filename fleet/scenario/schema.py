"""The scenario schema: every table and key of a scenario TOML, with its type and bounds."""

from __future__ import annotations

import re
from typing import Literal

import msgspec
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from agents.config import LearningConfig, Timeouts
from agents.dsi_config import MAX_NODES, DsiConfig
from bus_sim.world import WorldConfig
from fleet.scenario.ids import known_learner, known_strategy
from fleet.scenario.living import LivingConfig
from protocol import keys
from protocol.messages import Link

DEFAULT_SCENARIO = "quickstart.toml"
RUN_ID_SUFFIX = 9  # a run id is `<name>-<8 hex digits>`
MAX_NAME = 64 - RUN_ID_SUFFIX
# Numbers in schemas: no infinities or NaNs anywhere (also checked on the raw TOML for the
# tables other modules define); every magnitude bounded.
STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
# A sweep's conditions (strategies x N x scenarios x budgets x encodings) are bounded: each is
# a fleet of robot processes (the paper's sweep is 462 a seed).
MAX_CONDITIONS = 20_000
MAX_TEACHERS = 3  # teachers a CCL student meets (the paper's sequence)
MAX_SCENARIO_J = 24  # scenario j: model i learns session (6i+j) mod 25
MAX_DSI_NODES = MAX_NODES


class ScenarioError(ValueError):
    """An invalid scenario; the message names the key (and line) at fault."""


class CclConfig(BaseModel):
    """One student meets teachers in turn (paper Sec. V-A)."""

    model_config = STRICT

    scenario: int = Field(0, ge=0, le=MAX_SCENARIO_J,
                          description="j: model i learns session (6i+j) mod 25")
    teachers: int = Field(3, ge=1, le=MAX_TEACHERS,
                          description="teachers met in sequence (paper: 3)")
    strategy: str = Field("rr", description="membership-inference query strategy")
    n: int = Field(10, ge=1, le=10_000, description="pseudo-samples per place class")
    p_enc: Literal["f32", "f16", "topk"] = Field("f16", description="wire encoding of P(y|x)")
    x_dense: Literal["f32", "f16"] = Field("f16", description="wire encoding of dense x")
    p_k: int = Field(10, ge=1, le=4096, description="probabilities kept when p_enc = topk")

    @field_validator("strategy")
    @classmethod
    def _known_strategy(cls, v: str, info: ValidationInfo) -> str:
        return known_strategy(v, info.context)


class SweepConfig(BaseModel):
    """Conditions strategy x N x scenario j; robots are spawned once per scenario j."""

    model_config = STRICT

    strategies: list[str] = Field(min_length=1)
    n: list[int] = Field(min_length=1, description="pseudo-samples per class")
    scenarios: list[int] = Field(default_factory=lambda: list(range(6)), min_length=1)
    parallel: int = Field(1, ge=1, le=8, description="scenario fleets run at the same time")
    upper_bound: bool = Field(True, description="also train the all-classes supervised model")
    budgets_bytes: list[int] = Field(default_factory=list, max_length=1000, description=(
        "per-encounter budgets: each is a link whose window (budget_window_s) at its bandwidth "
        "carries this many bytes; the student fits N and the encoding to it"))
    budget_window_s: float = Field(10.0, gt=0, le=3600)
    p_encs: list[Literal["f32", "f16", "topk"]] = Field(
        default_factory=list, description="P(y|x) wire encodings to compare")

    @model_validator(mode="after")
    def _conditions_bounded(self) -> SweepConfig:
        count = (len(self.strategies) * len(self.n) * len(self.scenarios)
                 * max(1, len(self.budgets_bytes)) * max(1, len(self.p_encs)))
        if count > MAX_CONDITIONS:
            raise ValueError(f"the sweep has {count:,} conditions (strategies x n x scenarios x "
                             f"budgets x encodings); at most {MAX_CONDITIONS:,}")
        return self

    @field_validator("strategies")
    @classmethod
    def _known(cls, v: list[str], info: ValidationInfo) -> list[str]:
        for name in v:
            known_strategy(name, info.context)
        if len(set(v)) != len(v):
            raise ValueError("strategies repeat")
        return v

    @field_validator("n", "scenarios", "budgets_bytes")
    @classmethod
    def _distinct_in_bounds(cls, v: list[int], info: ValidationInfo) -> list[int]:
        what, lo, hi, shown = _SWEEP_LISTS[info.field_name]
        if any(not lo <= x <= hi for x in v) or len(set(v)) != len(v):
            raise ValueError(f"{what} must be distinct and in {shown}")
        return v


# The sweep's lists of numbers: each value distinct and in bounds (name, low, high, as said).
_SWEEP_LISTS = {"n": ("n values", 1, 10_000, "1..10000"),
                "scenarios": ("scenarios", 0, MAX_SCENARIO_J, f"0..{MAX_SCENARIO_J}"),
                "budgets_bytes": ("budgets_bytes", 1, 10**12, "1..10^12")}


def _link_fields() -> dict[str, tuple[type, object]]:
    """protocol.messages.Link's fields, bounds and descriptions as pydantic fields; `seed` is
    left out (the supervisor seeds each encounter's link with its stage)."""
    out: dict[str, tuple[type, object]] = {}
    for f in msgspec.inspect.type_info(Link).fields:
        if f.name == "seed":
            continue
        meta, t = f.type, f.type.type  # Annotated[..., Meta(...)] -> Metadata(type, ...)
        bounds = {b: getattr(t, b) for b in ("ge", "gt", "le", "lt") if getattr(t, b) is not None}
        py = float if isinstance(t, msgspec.inspect.FloatType) else int
        out[f.name] = (py, Field(f.default, description=meta.extra_json_schema["description"],
                                 **bounds))
    return out


LinkConfig = create_model(
    "LinkConfig", __config__=STRICT,
    __doc__="A [link] table: the fields of protocol.messages.Link (but its seed), and "
            "whether the student fits N and the encoding to it.",
    budget_aware=(bool, Field(False, description="the student fits N and encoding to it")),
    **_link_fields())


class StageLink(LinkConfig):
    stage: int = Field(ge=1, le=1000, description="the encounter this link applies to")


class Fault(BaseModel):
    """A fault injected into the first condition's encounter `stage`."""

    model_config = STRICT

    kind: Literal["kill", "stop", "partition", "drop", "duplicate", "restart"]
    stage: int = Field(ge=1, le=1000)
    robot: str | None = Field(None, description="kill/stop: default the stage's teacher")
    after_s: float = Field(0.0, ge=0, le=600, description="kill/stop this long into the stage")
    mid_transfer: bool = Field(False, description="kill: the teacher dies (SIGKILL) on "
                               "receiving the stage's query program, before it answers")
    loss: float = Field(0.5, ge=0, lt=1, description="drop: loss probability of the link")

    @model_validator(mode="after")
    def _restart_is_dsi(self) -> Fault:
        if self.kind == "restart" and not (self.robot in (None, "aggregator")
                                           or re.fullmatch(r"dsi\d{1,2}", self.robot)):
            raise ValueError("restart applies to DSI robots: the aggregator or a node dsi<k>")
        return self


class Scenario(BaseModel):
    model_config = STRICT

    name: str = Field(description="scenario name; also the run-folder and run-id prefix")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    mode: Literal["ccl", "dsi", "living"] = "ccl"
    ccl: CclConfig = Field(default_factory=CclConfig)
    sweep: SweepConfig | None = None
    dsi: DsiConfig = Field(default_factory=DsiConfig)
    living: LivingConfig = Field(default_factory=LivingConfig)  # mode "living": docs/fleet.md
    link: LinkConfig | None = None
    encounters: list[StageLink] = Field(default_factory=list)
    faults: list[Fault] = Field(default_factory=list)

    @model_validator(mode="after")
    def _faults_fit_mode(self) -> Scenario:
        for f in self.faults:
            if (f.kind == "restart") != (self.mode == "dsi"):
                raise ValueError(f"fault {f.kind!r} is not available in mode {self.mode!r} "
                                 "(DSI runs take restart; CCL runs the others)")
            if f.kind == "restart" and (f.robot or "").startswith("dsi") and \
                    int(f.robot[3:]) >= self.dsi.nodes:  # type: ignore[index]
                raise ValueError(f"restart fault: {f.robot} is not one of the "
                                 f"{self.dsi.nodes} DSI nodes")
            if f.kind == "restart" and f.robot in (None, "aggregator") and \
                    self.dsi.topology == "p2p":
                raise ValueError("restart fault: a p2p fleet has no aggregator; name a node")
        return self
    learning: LearningConfig = Field(default_factory=LearningConfig)
    world: WorldConfig = Field(default_factory=WorldConfig)
    timeouts: Timeouts = Field(default_factory=Timeouts)

    @field_validator("dsi")
    @classmethod
    def _known_learner(cls, v: DsiConfig) -> DsiConfig:
        if "learner" not in v.model_fields_set:  # the default is a built-in
            return v
        try:  # the [dsi] table's learner: built in or installed (agents.dsi_config says why)
            known_learner(v.learner)
        except ValueError as e:
            raise ValueError(f"learner: {e}") from None
        return v

    @field_validator("name")
    @classmethod
    def _name_is_id(cls, v: str) -> str:
        if len(v) > MAX_NAME:  # before check_id, which would echo it whole
            raise ValueError(f"scenario name is {len(v)} characters; at most {MAX_NAME} (the "
                             f"run id adds a {RUN_ID_SUFFIX}-character suffix)")
        keys.check_id(v, "scenario name")
        return v
