"""The class-incremental DSI protocol: districts, really-new classes, FT's stopping rule,
one curve point per session, ACIL-REG's lambda report (all in-process)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.analytic.acil_reg import ACILReg
from agents.learning.analytic.class_incremental import (
    plot_curves,
    run_cell,
    task_split_accuracy,
)
from agents.learning.analytic.experiment import (
    Task,
    class_incremental_tasks,
    default_methods,
    new_class_fraction,
    world_tasks,
)
from agents.learning.analytic.ft import FineTune
from agents.learning.analytic.sgd import SGDConfig
from agents.learning.analytic.splits import (
    cut_region_session,
    group_classes_along_axis,
    split_session,
)


def test_districts_are_contiguous_runs_along_the_long_axis() -> None:
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 100, 2000)  # a straight road, 10 classes of 10 m each
    xy = np.c_[3 * t, t + rng.normal(0, 0.5, t.size)]
    labels = np.minimum(t // 10, 9).astype(np.int64)
    g = group_classes_along_axis(xy, labels, 10, 5)
    assert sorted(np.unique(g)) == [0, 1, 2, 3, 4]
    assert np.all(np.diff(g) >= 0) or np.all(np.diff(g) <= 0)  # contiguous along the road
    assert np.all(np.bincount(g) == 2)  # equal frame mass: two classes each
    with pytest.raises(ValueError, match="groups"):
        group_classes_along_axis(xy, labels, 10, 11)
    with pytest.raises(ValueError, match="labels outside"):
        group_classes_along_axis(xy, labels, 5, 2)


def test_region_cut_keeps_only_district_frames_and_the_session_blocks() -> None:
    n = 900
    keep = (np.arange(n) // 100) % 2 == 0
    tr, te = cut_region_session(n, 3, keep, seed=5, train_per_session=120, test_per_session=40)
    assert keep[tr].all() and keep[te].all() and not set(tr) & set(te)
    assert tr.size == 120 and te.size == 40
    # The train/test blocks are those of the whole session (cut_session's rng stream).
    from agents.learning.analytic.splits import SESSION_CUT_TAG

    rng = np.random.default_rng(np.random.SeedSequence([5, 3, SESSION_CUT_TAG]))
    full_tr, full_te = split_session(n, test_frac=0.25, block=30, rng=rng)
    assert set(tr) <= set(full_tr) and set(te) <= set(full_te)
    with pytest.raises(ValueError, match="keep"):
        cut_region_session(n, 0, keep[:-1], seed=0, train_per_session=1, test_per_session=1)


@pytest.fixture(scope="module")
def small_world():
    from bus_sim.world import World, WorldConfig

    return World(WorldConfig(descriptor_dim=32), seed=0)


def test_world_class_incremental_tasks_bring_mostly_new_classes(small_world) -> None:
    kw = dict(patterns=(1, 2), sessions=6, train_per_session=60, test_per_session=20, seed=0)
    ci, classes = class_incremental_tasks(small_world, "netvlad", districts=3, **kw)
    di, _ = world_tasks(small_world, "netvlad", **kw)
    assert [t.task_id for t in ci] == [0, 0, 1, 1, 2, 2]
    ci_new = new_class_fraction(ci)  # [3 tasks, 2 Patterns]
    di_new = new_class_fraction(di)  # [6 sessions, 2 Patterns]
    assert ci_new.shape == (3, 2) and di_new.shape == (6, 2)
    np.testing.assert_array_equal(ci_new[:, 0], 1.0)  # districts are unions of Pattern-1 classes
    assert ci_new[1:, 1].min() >= 0.5  # finer Pattern: mostly new (border cells are shared)
    assert di_new[1:].mean() < 0.3  # today's protocol re-teaches the same places
    for t in ci:  # train and test frames of a session lie in its district
        assert t.X_train.shape[1] == 32 and len(t.y_test) > 0
        assert set(np.unique(t.y_train[:, 0])).isdisjoint(
            {c for s in ci if s.task_id != t.task_id for c in np.unique(s.y_test[:, 0])})
    assert classes == (small_world.s2_num_classes(1), small_world.s2_num_classes(2))


def _separable(classes: tuple[int, ...], n: int, seed: int, dim: int = 24):
    rng = np.random.default_rng(seed)
    means = np.random.default_rng(99).standard_normal((10, dim)) * 3
    y = rng.choice(classes, n)
    return (means[y] + rng.standard_normal((n, dim))).astype(np.float32), y.astype(np.int64)


def test_ft_stopping_rule_fits_each_task_and_then_forgets() -> None:
    cfg = SGDConfig(hidden=32, until_loss=0.01, max_epochs=300)
    ft = FineTune(24, 10, seed=1, cfg=cfg)
    (X1, y1), (X2, y2) = _separable((0, 1, 2), 150, 1), _separable((5, 6, 7), 150, 2)
    ft.fit_task(X1, y1)
    ft.fit_task(X2, y2)
    assert len(ft.records) == 2
    for r in ft.records:
        assert r.converged == (True,) and r.train_loss[0] <= 0.01 and 1 <= r.epochs[0] < 300
    assert np.mean(ft.predict(X2) == y2) > 0.95  # newest task fit
    assert np.mean(ft.predict(X1) == y1) < 0.2  # earlier classes forgotten (chance: 1/3)
    capped = FineTune(24, 10, seed=1, cfg=SGDConfig(hidden=4, until_loss=1e-9, max_epochs=2))
    capped.fit_task(X1, y1)
    assert capped.records[0].epochs == (2,) and capped.records[0].converged == (False,)
    fixed = FineTune(24, 10, seed=1, cfg=SGDConfig(hidden=4, epochs=3))
    fixed.fit_task(X1, y1)
    assert fixed.records[0].epochs == (3,)
    with pytest.raises(ValueError, match="until_loss"):
        SGDConfig(until_loss=0.0)


def test_task_split_accuracy_and_one_curve_point_per_session(tmp_path) -> None:
    tasks = []
    for s in range(5):
        cls = (0, 1, 2) if s < 3 else (5, 6, 7)
        (Xa, ya), (Xb, yb) = _separable(cls, 40, 10 + s), _separable(cls, 20, 20 + s)
        tasks.append(Task(f"s{s}", Xa, ya[:, None], Xb, yb[:, None], task_id=int(s >= 3)))
    acc = np.array([[0.1], [0.2], [0.3], [0.8], [1.0]])
    newest, earlier = task_split_accuracy(acc, tasks, 4)
    np.testing.assert_allclose(newest, [0.9])
    np.testing.assert_allclose(earlier, [0.2])
    first_new, first_old = task_split_accuracy(acc[:1], tasks, 0)
    assert first_new[0] == 0.1 and np.isnan(first_old[0])

    methods = default_methods(expansion=48, sgd=SGDConfig(hidden=8, until_loss=0.05,
                                                           max_epochs=50), buffer_size=30)
    cell = run_cell(tasks, (10,), methods, seed=0)
    assert np.asarray(cell["new_class_fraction"])[:, 0].tolist() == [1.0, 1.0]
    for name, m in cell["methods"].items():
        assert m["session"] == [1, 2, 3, 4, 5], name
        assert np.asarray(m["avg_acc"]).shape == (5, 1)
        assert np.asarray(m["newest"]).shape == (5, 1)
    assert len(cell["methods"]["FT"]["epochs"]) == 5
    lam = cell["methods"]["ACIL-REG"]["lambda"]
    assert cell["methods"]["ACIL-REG"]["expansion"] == 48 and len(lam) == 1
    final_only = run_cell(tasks, (10,), {"ACIL": methods["ACIL"]}, seed=0, eval_every=0)
    assert final_only["methods"]["ACIL"]["session"] == [5]
    np.testing.assert_allclose(final_only["methods"]["ACIL"]["avg_acc"][-1],
                               cell["methods"]["ACIL"]["avg_acc"][-1])
    plot_curves({"class/netvlad": [cell]}, tmp_path / "c.png", ["netvlad"])
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_acil_reg_reports_the_lambda_gcv_chose() -> None:
    X, y = _separable((0, 1, 2, 3), 200, 3)
    m = ACILReg(24, 10, seed=0, expansion=96)
    m.fit_task(X, y)
    (rep,) = m.lambda_report()
    assert m.expansion == 96 > 24
    unit = np.trace(m.stats.R) / 96
    assert rep["lambda"] == pytest.approx(m.lambdas[0])
    assert rep["relative"] == pytest.approx(m.rel_grid[rep["grid_index"]], rel=1e-6)
    assert rep["lambda"] == pytest.approx(rep["relative"] * unit)
    assert rep["at_edge"] == (rep["grid_index"] in (0, len(m.rel_grid) - 1))
