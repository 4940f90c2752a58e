"""Scenario TOML: schema, validation with key + line in every error, and the embedded default."""

from __future__ import annotations

import datetime
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import msgspec
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from agents.config import LearningConfig, Timeouts
from agents.dsi_config import DsiConfig
from bus_sim.world import WorldConfig
from fleet.live_config import FleetConfig
from fleet.scenario_checks import does_nothing
from fleet.scenario_lines import error_lines
from protocol import keys
from protocol.messages import Link
from recordings.files import SCENARIO_CAP, InputFileError, read_capped, short

DEFAULT_SCENARIO = "quickstart.toml"
RUN_ID_SUFFIX = 9  # a run id is `<name>-<8 hex digits>`
MAX_NAME = 64 - RUN_ID_SUFFIX
# Numbers in schemas: no infinities or NaNs anywhere (also checked on the raw TOML for the
# tables other modules define); every magnitude bounded.
STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)


class ScenarioError(ValueError):
    """An invalid scenario; the message names the key (and line) at fault."""


class CclConfig(BaseModel):
    """One student meets teachers in turn (paper Sec. V-A)."""

    model_config = STRICT

    scenario: int = Field(0, ge=0, le=24, description="j: model i learns session (6i+j) mod 25")
    teachers: int = Field(3, ge=1, le=3, description="teachers met in sequence (paper: 3)")
    strategy: str = Field("rr", description="membership-inference query strategy")
    n: int = Field(10, ge=1, le=10_000, description="pseudo-samples per place class")
    p_enc: Literal["f32", "f16", "topk"] = Field("f16", description="wire encoding of P(y|x)")
    x_dense: Literal["f32", "f16"] = Field("f16", description="wire encoding of dense x")
    p_k: int = Field(10, ge=1, le=4096, description="probabilities kept when p_enc = topk")

    @field_validator("strategy")
    @classmethod
    def _known_strategy(cls, v: str) -> str:
        from agents.learning.ccl.registry import REGISTRY

        if v not in REGISTRY:
            raise ValueError(f"unknown strategy {v!r}; known: {', '.join(sorted(REGISTRY))}")
        return v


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

    @field_validator("strategies")
    @classmethod
    def _known(cls, v: list[str]) -> list[str]:
        for name in v:
            CclConfig._known_strategy(name)
        if len(set(v)) != len(v):
            raise ValueError("strategies repeat")
        return v

    @field_validator("n")
    @classmethod
    def _n(cls, v: list[int]) -> list[int]:
        if any(not 1 <= x <= 10_000 for x in v) or len(set(v)) != len(v):
            raise ValueError("n values must be distinct and in 1..10000")
        return v

    @field_validator("scenarios")
    @classmethod
    def _scenarios(cls, v: list[int]) -> list[int]:
        if any(not 0 <= x <= 24 for x in v) or len(set(v)) != len(v):
            raise ValueError("scenarios must be distinct and in 0..24")
        return v

    @field_validator("budgets_bytes")
    @classmethod
    def _budgets(cls, v: list[int]) -> list[int]:
        if any(not 1 <= x <= 10**12 for x in v) or len(set(v)) != len(v):
            raise ValueError("budgets_bytes must be distinct and in 1..10^12")
        return v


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
        if self.kind == "restart" and self.robot not in (None, "aggregator"):
            raise ValueError("restart applies to the DSI aggregator only")
        return self


class Scenario(BaseModel):
    model_config = STRICT

    name: str = Field(description="scenario name; also the run-folder and run-id prefix")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    mode: Literal["ccl", "dsi", "fleet"] = "ccl"
    ccl: CclConfig = Field(default_factory=CclConfig)
    sweep: SweepConfig | None = None
    dsi: DsiConfig = Field(default_factory=DsiConfig)
    fleet: FleetConfig = Field(default_factory=FleetConfig)  # mode "fleet": docs/fleet.md
    link: LinkConfig | None = None
    encounters: list[StageLink] = Field(default_factory=list)
    faults: list[Fault] = Field(default_factory=list)

    @model_validator(mode="after")
    def _faults_fit_mode(self) -> Scenario:
        for f in self.faults:
            if (f.kind == "restart") != (self.mode == "dsi"):
                raise ValueError(f"fault {f.kind!r} is not available in mode {self.mode!r} "
                                 "(DSI runs take restart; CCL runs the others)")
        return self
    learning: LearningConfig = Field(default_factory=LearningConfig)
    world: WorldConfig = Field(default_factory=WorldConfig)
    timeouts: Timeouts = Field(default_factory=Timeouts)

    @field_validator("name")
    @classmethod
    def _name_is_id(cls, v: str) -> str:
        if len(v) > MAX_NAME:  # before check_id, which would echo it whole
            raise ValueError(f"scenario name is {len(v)} characters; at most {MAX_NAME} (the "
                             f"run id adds a {RUN_ID_SUFFIX}-character suffix)")
        keys.check_id(v, "scenario name")
        return v


def default_text() -> str:
    return resources.files("fleet.data").joinpath(DEFAULT_SCENARIO).read_text()


def load(path: str | Path | None) -> tuple[Scenario, str]:
    """Parse and validate a scenario file (None = the embedded default); return it and its text.

    The file must be a regular file of at most SCENARIO_CAP bytes (a FIFO, a device such as
    /dev/zero or a huge file is refused before it is read)."""
    if path is None:
        text, where = default_text(), f"<embedded {DEFAULT_SCENARIO}>"
    else:
        try:
            raw = read_capped(path, SCENARIO_CAP, "scenario")
        except InputFileError as e:
            raise ScenarioError(str(e)) from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ScenarioError(f"{short(str(path))}: scenario is not UTF-8 text") from None
        where = short(str(path))
    return parse(text, where), text


def parse(text: str, where: str = "<scenario>") -> Scenario:
    """Validate a scenario: TOML, then finite values only, then the schema with strict types
    (no booleans or strings where numbers belong), then settings that would do nothing."""
    try:
        data = tomllib.loads(text)
        errors = list(_not_plain_numbers(data, ()))
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{where}: not valid TOML: {short(str(e), 300)}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not a scenario: arrays or tables nested too deeply") \
            from None
    if not errors:
        try:
            # JSON mode + strict: ints stay ints (a bool or "3" is refused), arrays may fill
            # tuples; non-finite floats were refused above.
            sc = Scenario.model_validate_json(json.dumps(data), strict=True)
        except ValidationError as e:
            errors = [(err["loc"], "unknown key" if err["type"] == "extra_forbidden"
                       else err["msg"]) for err in e.errors(include_url=False)]
        else:
            errors = does_nothing(sc)
    if errors:
        raise ScenarioError(error_lines(where, errors, text))
    return sc


def _not_plain_numbers(value: Any, loc: tuple[int | str, ...]):
    """(loc, why) for every infinity, NaN, date or time in the TOML data."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _not_plain_numbers(v, (*loc, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _not_plain_numbers(v, (*loc, i))
    elif isinstance(value, float) and not math.isfinite(value):
        yield loc, f"{value} is not a finite number"
    elif isinstance(value, (datetime.date, datetime.time)):
        yield loc, "a date or time is not a scenario value"
