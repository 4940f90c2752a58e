"""The DSI table's pieces in the fleet's data path: class-incremental districts and ACIL-REG's
buffer layer in a node's session, the aggregator's `acil` / `acil-reg` learners equal to the
in-process ACIL / ACILReg, and the [dsi] settings that would do nothing refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from agents.dsi_config import DsiConfig
from agents.learning.analytic.acil import ACIL
from agents.learning.analytic.acil_reg import ACILReg
from agents.learning.analytic.dsi_learner import solve
from agents.learning.analytic.experiment import world_tasks
from agents.learning.analytic.fleet_data import feature_dim, reference, rel_diff, session_data
from agents.learning.analytic.teachers import num_classes
from bus_sim.world import World, WorldConfig
from fleet import scenario as scenario_mod


@pytest.fixture(scope="module")
def world():
    return World(WorldConfig(descriptor_dim=16), seed=0)


def test_a_nodes_class_incremental_buffered_session_is_the_in_process_task(world):
    """With [dsi] districts and buffer a node's unit is world_tasks' class-incremental task,
    its features ACILReg's buffer layer of the same seed; the pooled statistics solve, with
    the aggregator's learners, to the in-process ACIL-REG's and ACIL's W."""
    d = DsiConfig(nodes=2, sessions=6, districts=3, pattern=2, train_per_session=40,
                  test_per_session=15, buffer=32, buffer_seed=9, learner="acil-reg",
                  min_class_count=1)
    tasks, classes = world_tasks(world, "netvlad", patterns=(2,), sessions=6, districts=3,
                                 train_per_session=40, test_per_session=15, seed=4)
    reg = ACILReg(16, classes, seed=9, expansion=32)
    for i, task in enumerate(tasks):
        data = session_data(world, i, world.training_dates[i], d, seed=4)
        assert np.array_equal(data.X_train, reg.features(task.X_train))
        assert np.array_equal(data.X_test, reg.features(task.X_test))
        assert np.array_equal(data.descriptors_train, task.X_train)
        assert np.array_equal(data.y_train, task.y_train[:, 0])
        reg.fit_task(task.X_train, task.y_train)
    assert feature_dim(world, d) == 32 and num_classes(world, d) == classes[0]
    pooled = reference(world, d, 4, list(range(6))).pooled
    assert pooled.count == reg.stats.count
    assert rel_diff(solve("acil-reg", pooled, 123.0), reg.W) < 1e-10  # lam is not read
    plain = d.model_copy(update={"buffer": 0, "learner": "acil"})
    acil = ACIL(16, classes)
    for t in tasks:
        acil.fit_task(t.X_train, t.y_train)
    assert rel_diff(solve("acil", reference(world, plain, 4, list(range(6))).pooled, 5.0),
                    acil.W) < 1e-12


def test_grid_truth_labels_are_the_ccl_teachers_class_space(world):
    d = DsiConfig(nodes=1, sessions=1, labels="grid_truth", train_per_session=30)
    data = session_data(world, 0, world.training_dates[0], d, seed=0)
    assert num_classes(world, d) == world.num_classes
    assert np.array_equal(data.y_train,
                          world.session(world.training_dates[0]).label[data.train_frames])


@pytest.mark.parametrize("text, what", [
    ('learner = "acil-reg"\n', "set [dsi] buffer"),
    ('keep_models = true\ntopology = "p2p"\n', "keep_models"),
    ("districts = 4\nsessions = 3\nnodes = 1\n", "every district needs a session"),
    ('labels = "grid_truth"\ntau = 0.5\n', "tau filters teacher labels"),
])
def test_dsi_table_settings_that_cannot_work_are_named(text, what):
    with pytest.raises(scenario_mod.ScenarioError) as e:
        scenario_mod.parse('name = "x"\nmode = "dsi"\n[dsi]\n' + text)
    assert what in str(e.value)
