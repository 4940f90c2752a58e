"""World difficulty knobs (docs/world.md "Difficulty"): defaults unchanged, each knob does what
its physical reading says, and the 100-class grid."""

from __future__ import annotations

import numpy as np
import pytest

from bus_sim.world import World, WorldConfig


@pytest.fixture(scope="module")
def default_world() -> World:
    return World(seed=0)


def test_defaults_are_todays_world() -> None:
    c = WorldConfig()
    assert (c.route_region, c.nuisance_scale, c.embed_label_noise, c.grid_classes) == (
        1.0, 1.0, 0.0, "populated")
    with pytest.raises(ValueError):
        WorldConfig(route_region=0.0)
    with pytest.raises(ValueError):
        WorldConfig(grid_classes="some")


def test_all_cells_grid_is_the_papers_100_classes(default_world) -> None:
    w = World(WorldConfig(grid_classes="all"), seed=0)
    assert w.num_classes == 100 and default_world.num_classes == 64
    s = w.session(w.training_dates[0])
    cell = w.grid.cell_index(s.x, s.y)
    assert np.array_equal(s.label, cell)  # class id = cell index
    X, _ = w.features(w.test_date)
    assert X.shape[1] == 100


def test_nuisance_scale_scales_appearance_change(default_world) -> None:
    date = default_world.training_dates[3]
    spread = {}
    for k in (0.0, 1.0, 2.0):
        w = default_world if k == 1.0 else World(WorldConfig(nuisance_scale=k), seed=0)
        s = w.session(date)
        spread[k] = float(np.mean((s.obs - s.scene) ** 2))
    assert spread[0.0] < 1e-8 < spread[1.0] < spread[2.0]
    same = World(WorldConfig(nuisance_scale=1.0), seed=0).session(date)
    assert np.array_equal(same.obs, default_world.session(date).obs)


def _mean_class_jaccard(w: World) -> float:
    sets = [set(np.unique(w.session(d).label).tolist()) for d in w.training_dates[:6]]
    return float(np.mean([len(a & b) / len(a | b) for i, a in enumerate(sets)
                          for b in sets[i + 1:]]))


def test_route_region_lowers_overlap_between_training_sessions(default_world) -> None:
    w = World(WorldConfig(route_region=0.3), seed=0)
    assert _mean_class_jaccard(w) < _mean_class_jaccard(default_world) - 0.2
    # The embedding and test sessions still drive the whole campus.
    assert np.array_equal(w.session(w.test_date).x, default_world.session(w.test_date).x)


def test_embed_label_noise_weakens_the_embedding(default_world) -> None:
    w = World(WorldConfig(embed_label_noise=0.6), seed=0)
    date = default_world.training_dates[5]
    acc = {}
    for name, world in (("clean", default_world), ("noisy", w)):
        X, y = world.features(date)
        acc[name] = float((X.argmax(1) == y).mean())
    assert acc["noisy"] < acc["clean"] - 0.05
