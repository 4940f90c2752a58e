"""Experiment engine: protocol bookkeeping, exact bytes, subset == sweep determinism."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.ccl.experiment import (
    ExperimentConfig,
    derive_seed,
    model_data,
    run_condition,
    session_index,
)
from agents.learning.ccl.wire import WireEncoding, predicted_set_bytes
from agents.learning.mlp import TrainConfig
from tests.helpers.ccl_synthetic import CFG, C, synthetic_by_date


@pytest.fixture(scope="module")
def data():
    return synthetic_by_date()


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def test_session_schedule_is_the_papers() -> None:
    assert [session_index(i, 0) for i in range(4)] == [0, 6, 12, 18]
    assert [session_index(i, 5) for i in range(4)] == [5, 11, 17, 23]
    assert session_index(3, 7) == 0  # (18 + 7) mod 25


def test_seeds_depend_only_on_seed_scenario_stage_role() -> None:
    a = derive_seed(0, 1, 2, "program")
    assert a == derive_seed(0, 1, 2, "program")
    assert len({a, derive_seed(1, 1, 2, "program"), derive_seed(0, 2, 2, "program"),
                derive_seed(0, 1, 3, "program"), derive_seed(0, 1, 2, "distill")}) == 5
    with pytest.raises(ValueError):
        derive_seed(0, 0, 0, "strategy")


def test_model_classes_are_k_of_the_session(data) -> None:
    by_date, _ = data
    cl, X, y = model_data(by_date, 1, 2, seed=0, cfg=CFG)
    assert cl.size == 4 and set(np.unique(y)) == set(cl)
    assert X.shape == (y.size, C)
    np.testing.assert_allclose(np.sort(X[0])[-3:], [1 / 3, 1 / 2, 1.0], rtol=1e-6)  # k-hot RRF


def test_condition_rows_and_exact_bytes(data) -> None:
    by_date, test = data
    enc = WireEncoding(p="topk", p_k=4)
    rows = run_condition(by_date, test, C, "rr", 3, 0, seed=0, encoding=enc, config=CFG)
    assert [r["stage"] for r in rows] == [0, 1, 2, 3]
    assert rows[0]["pseudo_samples"] == 0 and rows[0]["known_classes"] == 4
    for r in rows[1:]:
        assert r["pseudo_samples"] == 3 * 4
        assert r["bytes"] == predicted_set_bytes(12, 0, C, 10, enc)
        assert 0.0 <= r["accuracy"] <= 1.0 and 0.0 <= r["macro_accuracy"] <= 1.0
    assert rows[-1]["known_classes"] >= rows[0]["known_classes"]
    prior = run_condition(by_date, test, C, "prior", 2, 0, seed=0, encoding=enc, config=CFG)
    assert all(r["query_bytes"] > 0 for r in prior[1:])


def test_subset_reproduces_sweep(data) -> None:
    by_date, test = data
    cache: dict = {}
    sweep = {}
    for strategy in ("entropy", "mixup", "boundary"):
        for scenario in (1, 4):
            sweep[strategy, scenario] = run_condition(by_date, test, C, strategy, 2, scenario,
                                                      seed=3, config=CFG, cache=cache)
    alone = run_condition(by_date, test, C, "mixup", 2, 4, seed=3, config=CFG)  # no cache
    assert _strip(alone) == _strip(sweep["mixup", 4])
    # Common random numbers: every strategy starts from the same stage-0 student.
    assert len({sweep[s, 1][0]["accuracy"] for s in ("entropy", "mixup", "boundary")}) == 1


def test_bad_condition_arguments(data) -> None:
    by_date, test = data
    with pytest.raises(ValueError, match="unknown strategy"):
        run_condition(by_date, test, C, "magic", 2, 0, seed=0, config=CFG)
    with pytest.raises(ValueError, match="scenario"):
        run_condition(by_date, test, C, "rr", 2, 6, seed=0, config=CFG)


def test_raw_cpm_inputs_and_us_queries(data) -> None:
    by_date, test = data
    cfg = ExperimentConfig(k_classes=4, input_repr="cpm",
                           train=TrainConfig(hidden=32, steps=30, min_epochs=2), distill_steps=30)
    rows = run_condition(by_date, test, C, "us", 2, 3, seed=0, config=cfg,
                         encoding=WireEncoding(x_dense="f32", p="f32"))
    assert [r["stage"] for r in rows] == [0, 1, 2, 3]
    # US rows are dense: |C| float32 x + |C| float32 P per sample.
    assert all(r["bytes"] == r["pseudo_samples"] * 8 * C for r in rows[1:])
    with pytest.raises(ValueError, match="input_repr"):
        ExperimentConfig(input_repr="pixels")


def test_distill_steps_set_the_students_distillation_only(data, monkeypatch) -> None:
    """`distill_steps` is the budget of L-bar; the stage-0 and teacher models keep train.steps."""
    import dataclasses

    from agents.learning.ccl import experiment, pipeline

    seen: dict[str, list[int]] = {"distill": [], "supervised": []}
    real_distill, real_sup = pipeline.distill, experiment.train_supervised

    def distill(*a, config=None, **k):
        seen["distill"].append(config.steps)
        return real_distill(*a, config=config, **k)

    def supervised(*a, config=None, **k):
        seen["supervised"].append(config.steps)
        return real_sup(*a, config=config, **k)

    monkeypatch.setattr(pipeline, "distill", distill)
    monkeypatch.setattr(experiment, "train_supervised", supervised)
    by_date, test = data
    rows = {}
    for steps in (None, 7):
        cfg = dataclasses.replace(CFG, distill_steps=steps)
        rows[steps] = run_condition(by_date, test, C, "rr", 2, 0, seed=0, config=cfg)
    assert seen["distill"] == [30] * 3 + [7] * 3  # None: train.steps
    assert seen["supervised"] and set(seen["supervised"]) == {30}
    assert rows[None][0]["accuracy"] == rows[7][0]["accuracy"]  # the same stage-0 student
    assert _strip(rows[None][1:]) != _strip(rows[7][1:])  # another budget, another student
    with pytest.raises(ValueError, match="distill_steps"):
        ExperimentConfig(distill_steps=0)
