"""Scenario TOML: schema, validation with key + line in every error, and the embedded default."""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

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
from protocol import keys
from protocol.messages import Link

DEFAULT_SCENARIO = "quickstart.toml"


class ScenarioError(ValueError):
    """An invalid scenario; the message names the key (and line) at fault."""


class CclConfig(BaseModel):
    """One student meets teachers in turn (paper Sec. V-A)."""

    model_config = ConfigDict(extra="forbid")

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

    model_config = ConfigDict(extra="forbid")

    strategies: list[str] = Field(min_length=1)
    n: list[int] = Field(min_length=1, description="pseudo-samples per class")
    scenarios: list[int] = Field(default_factory=lambda: list(range(6)), min_length=1)
    parallel: int = Field(1, ge=1, le=8, description="scenario fleets run at the same time")
    upper_bound: bool = Field(True, description="also train the all-classes supervised model")
    budgets_bytes: list[int] = Field(default_factory=list, description=(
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
    "LinkConfig", __config__=ConfigDict(extra="forbid"),
    __doc__="A [link] table: the fields of protocol.messages.Link (but its seed), and "
            "whether the student fits N and the encoding to it.",
    budget_aware=(bool, Field(False, description="the student fits N and encoding to it")),
    **_link_fields())


class StageLink(LinkConfig):
    stage: int = Field(ge=1, le=1000, description="the encounter this link applies to")


class Fault(BaseModel):
    """A fault injected into the first condition's encounter `stage`."""

    model_config = ConfigDict(extra="forbid")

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
    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="scenario name; also the run-folder prefix")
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
        keys.check_id(v, "scenario name")
        return v


@dataclass(frozen=True)
class Condition:
    """One row group of the results: a strategy, an N and a scenario j."""

    strategy: str
    n: int
    scenario: int
    budget: int = 0  # bytes the encounter's window can carry; 0 = the scenario's link
    p_enc: str = ""  # wire encoding of P(y|x); "" = the scenario's [ccl] p_enc


def conditions(sc: Scenario) -> list[Condition]:
    """Every condition of the scenario, scenario-major (robots are built once per j)."""
    if sc.sweep is None:
        return [Condition(sc.ccl.strategy, sc.ccl.n, sc.ccl.scenario)]
    return [Condition(s, n, j, b, e) for j in sc.sweep.scenarios for s in sc.sweep.strategies
            for n in sc.sweep.n for b in (sc.sweep.budgets_bytes or [0])
            for e in (sc.sweep.p_encs or [""])]


def parse_only(spec: str) -> dict[str, set[str]]:
    """`strategy=rr,n=10,scenario=0` (a key may repeat: `n=5,n=10`) -> {key: values}."""
    out: dict[str, set[str]] = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        key, sep, value = part.partition("=")
        if not sep or key not in ("strategy", "n", "scenario", "budget", "p_enc") or not value:
            raise ScenarioError(f"--only: {part!r} is not KEY=VALUE with KEY in "
                                "strategy, n, scenario, budget, p_enc")
        out.setdefault(key, set()).add(value)
    return out


def select(conds: list[Condition], only: dict[str, set[str]]) -> list[Condition]:
    picked = [c for c in conds
              if all(str(getattr(c, k)) in vals for k, vals in only.items())]
    if not picked:
        raise ScenarioError(f"--only matches no condition of this scenario: {only}")
    return picked


def default_text() -> str:
    return resources.files("fleet.data").joinpath(DEFAULT_SCENARIO).read_text()


def load(path: str | Path | None) -> tuple[Scenario, str]:
    """Parse and validate a scenario file (None = the embedded default); return it and its text."""
    if path is None:
        text, where = default_text(), f"<embedded {DEFAULT_SCENARIO}>"
    else:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise ScenarioError(f"{path}: cannot read scenario: {e.strerror}") from None
        except UnicodeDecodeError:
            raise ScenarioError(f"{path}: scenario is not UTF-8 text") from None
        where = str(path)
    return parse(text, where), text


def parse(text: str, where: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{where}: not valid TOML: {e}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        lines = []
        for err in e.errors():
            loc = ".".join(str(p) for p in err["loc"])
            line = _line_of(text, err["loc"])
            at = f" (line {line})" if line else ""
            what = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            lines.append(f"  {loc}{at}: {what}")
        raise ScenarioError(f"{where}: invalid scenario:\n" + "\n".join(lines)) from None


def _line_of(text: str, loc: tuple[int | str, ...]) -> int | None:
    """Best-effort line number of a dotted key inside its [table] in the TOML text."""
    names = [str(p) for p in loc if isinstance(p, str)]
    if not names:
        return None
    *tables, leaf = names
    table = ".".join(tables)
    current = ""
    key_re = re.compile(rf"^\s*{re.escape(leaf)}\s*=")
    inline_re = re.compile(rf"^\s*{re.escape(table)}\s*=\s*\{{.*\b{re.escape(leaf)}\s*=")
    for i, line in enumerate(text.splitlines(), start=1):
        header = re.match(r"^\s*\[+\s*([^\]]+?)\s*\]+", line)
        if header:
            current = header.group(1)
            if current == ".".join(names):
                return i
            continue
        if current == table and key_re.match(line):
            return i
        if table and current == "" and inline_re.match(line):
            return i
    return None
