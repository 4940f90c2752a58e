"""WorldConfig: the [world] table rejects unknown keys and out-of-range values."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from bus_sim.world import S2Pattern, WorldConfig


def test_defaults_are_the_paper_world():
    c = WorldConfig()
    assert c.grid_size == 10 and c.source == "simulated" and c.descriptor_dim == 4096
    assert len(c.s2_patterns) == 5
    assert WorldConfig.model_validate(c.model_dump()) == c
    assert c.digest() == WorldConfig().digest() != WorldConfig(grid_size=9).digest()


@pytest.mark.parametrize(
    "bad",
    [
        {"grid_sise": 10},  # unknown key (typo)
        {"grid_size": 1},
        {"grid_size": 10.5},
        {"route_keep": 0.0},
        {"frame_period_s": -1},
        {"snow_amp": 99.0},
        {"source": "webcam"},
        {"source": "nclt"},  # needs nclt_root
        {"source": "features"},  # needs features_path
        {"place_lengthscale_m": 50.0, "coarse_lengthscale_m": 20.0},
        {"s2_patterns": [{"level": 30, "min_samples": 5}]},
        {"s2_patterns": [{"level": 17, "min_samples": 5, "extra": 1}]},
        {"s2_patterns": []},
    ],
)
def test_rejects_bad_tables(bad):
    with pytest.raises(ValidationError):
        WorldConfig.model_validate(bad)


def test_accepts_valid_tables_and_is_frozen():
    c = WorldConfig.model_validate(
        {"grid_size": 8, "s2_patterns": [{"level": 17, "min_samples": 5}],
         "source": "features", "features_path": "f.npz"}
    )
    assert c.s2_patterns == (S2Pattern(level=17, min_samples=5),)
    with pytest.raises(ValidationError):
        c.grid_size = 3  # type: ignore[misc]
