"""The scenario: its schema, how a TOML file is read and checked, its conditions and robot ids."""

from fleet.scenario.load import default_text, load, parse
from fleet.scenario.schema import (
    DEFAULT_SCENARIO,
    MAX_NAME,
    RUN_ID_SUFFIX,
    CclConfig,
    Fault,
    Scenario,
    ScenarioError,
    StageLink,
    SweepConfig,
)

__all__ = ["DEFAULT_SCENARIO", "MAX_NAME", "RUN_ID_SUFFIX", "CclConfig", "Fault", "Scenario",
           "ScenarioError", "StageLink", "SweepConfig", "default_text", "load", "parse"]
