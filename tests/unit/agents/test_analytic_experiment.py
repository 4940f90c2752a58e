"""Experiment engine on synthetic sessions: determinism, metrics, zero forgetting of ACIL."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.analytic import Statistics
from agents.learning.analytic.acil import ACIL
from agents.learning.analytic.experiment import (
    Task,
    default_methods,
    run_protocol,
    table_markdown,
)
from agents.learning.analytic.learner import heads_one_hot
from agents.learning.analytic.sgd import SGDConfig
from agents.learning.analytic.splits import split_session

DIM, CLASSES = 48, (6, 9)


def _sessions(n_sessions: int, seed: int) -> list[Task]:
    """Places with fixed prototypes; each session sees a drifting subset of places."""
    rng = np.random.default_rng(seed)
    protos = rng.standard_normal((18, DIM))
    tasks = []
    for s in range(n_sessions):
        places = rng.choice(18, 8, replace=False)
        drift = 0.3 * rng.standard_normal(DIM)

        def draw(n, places=places, drift=drift):
            p = rng.choice(places, n)
            X = protos[p] + drift + 0.5 * rng.standard_normal((n, DIM))
            X /= np.linalg.norm(X, axis=1, keepdims=True)
            return X.astype(np.float32), np.stack([p % 6, p // 2], axis=1).astype(np.int64)

        Xtr, ytr = draw(60)
        Xte, yte = draw(30)
        tasks.append(Task(f"s{s}", Xtr, ytr, Xte, yte))
    return tasks


def _methods():
    return default_methods(expansion=64, sgd=SGDConfig(hidden=16, epochs=3), buffer_size=40)


def test_protocol_is_deterministic_and_metrics_are_consistent() -> None:
    tasks = _sessions(4, seed=1)
    a = run_protocol(tasks, CLASSES, _methods(), seed=3)
    b = run_protocol(tasks, CLASSES, _methods(), seed=3)
    assert list(a) == ["FT", "Replay", "ACIL", "ACIL-REG"]
    for name in a:
        for t in range(4):
            np.testing.assert_array_equal(a[name].per_session[t], b[name].per_session[t])
            assert a[name].per_session[t].shape == (t + 1, 2)
            np.testing.assert_allclose(a[name].avg_acc[t], a[name].per_session[t].mean(axis=0))
            assert np.all((a[name].macro_acc[t] >= 0) & (a[name].macro_acc[t] <= 1))


def test_acil_in_protocol_equals_batch_solution_after_final_session() -> None:
    tasks = _sessions(5, seed=2)
    learner = ACIL(DIM, CLASSES)
    for t in tasks:
        learner.fit_task(t.X_train, t.y_train)
    X = np.concatenate([t.X_train for t in tasks])
    Y = heads_one_hot(np.concatenate([t.y_train for t in tasks]), CLASSES)
    batch = Statistics(DIM, sum(CLASSES), keep_raw=False).update(X, Y).solve(1.0)
    assert np.linalg.norm(learner.W - batch) / np.linalg.norm(batch) < 1e-12
    res = run_protocol(tasks, CLASSES, {"ACIL": _methods()["ACIL"]}, seed=0, eval_at=[4])
    allX = np.concatenate([t.X_test for t in tasks])
    ally = np.concatenate([t.y_test for t in tasks])
    sc = allX.astype(np.float64) @ batch
    batch_pred = np.stack([sc[:, :6].argmax(1), sc[:, 6:].argmax(1)], axis=1)
    per = [
        np.mean(batch_pred[30 * i : 30 * i + 30] == ally[30 * i : 30 * i + 30], axis=0)
        for i in range(5)
    ]
    np.testing.assert_allclose(res["ACIL"].avg_acc[4], np.mean(per, axis=0))


def test_split_session_blocks_are_disjoint_and_cover() -> None:
    tr, te = split_session(1000, test_frac=0.25, block=30, rng=np.random.default_rng(0))
    assert np.intersect1d(tr, te).size == 0 and tr.size + te.size == 1000
    assert 200 <= te.size <= 300


def test_bad_eval_steps_and_table() -> None:
    tasks = _sessions(2, seed=3)
    with pytest.raises(ValueError):
        run_protocol(tasks, CLASSES, _methods(), seed=0, eval_at=[5])
    with pytest.raises(ValueError):
        run_protocol([], CLASSES, _methods(), seed=0)
    summary = {"netvlad": {"ACIL": {"avg_acc": [0.5, 0.7], "macro_acc": [0.4, 0.6]}}}
    md = table_markdown(summary, "avg_acc")
    assert "| ACIL | 60.0 ± 14.1 | 60.0 |" in md
