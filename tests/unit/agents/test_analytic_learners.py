"""Learners: Woodbury recursion = closed form, GCV from statistics = explicit GCV, baselines."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Ridge

from agents.learning.analytic import Statistics
from agents.learning.analytic.acil import ACIL
from agents.learning.analytic.acil_reg import ACILReg, RandomBuffer, gcv_solve
from agents.learning.analytic.cplanet import CPlanetHeads, codebook_from_labels
from agents.learning.analytic.ft import FineTune
from agents.learning.analytic.learner import Learner, heads_one_hot
from agents.learning.analytic.replay import Replay
from agents.learning.analytic.sgd import SGDConfig

DIM = 64
CLASSES = (7, 11)


def _tasks(sizes, seed=0, dim=DIM, classes=CLASSES):
    rng = np.random.default_rng(seed)
    out = []
    for n in sizes:
        X = rng.standard_normal((n, dim))
        X /= np.linalg.norm(X, axis=1, keepdims=True)
        y = np.stack([rng.integers(0, c, n) for c in classes], axis=1)
        out.append((X, y))
    return out


def test_woodbury_recursion_equals_closed_form_and_pooled_ridge() -> None:
    tasks = _tasks([5, 40, 1, 130, 17, 90], seed=1)  # includes tasks smaller than dim
    rec, closed = ACIL(DIM, CLASSES, form="recursive"), ACIL(DIM, CLASSES, form="closed")
    for X, y in tasks:
        rec.fit_task(X, y)
        closed.fit_task(X, y)
        rel = np.linalg.norm(rec.W - closed.W) / np.linalg.norm(closed.W)
        assert rel < 1e-9
    X = np.concatenate([t[0] for t in tasks])
    y = np.concatenate([t[1] for t in tasks])
    sk = Ridge(alpha=1.0, fit_intercept=False).fit(X, heads_one_hot(y, CLASSES)).coef_.T
    assert np.linalg.norm(rec.W - sk) / np.linalg.norm(sk) < 1e-9
    np.testing.assert_array_equal(rec.predict(X[:20]), closed.predict(X[:20]))
    assert isinstance(rec, Learner)


def test_gcv_from_statistics_equals_explicit_gcv() -> None:
    ((X, y),) = _tasks([150], seed=2)
    Y = heads_one_hot(y, CLASSES)
    stats = Statistics(DIM, sum(CLASSES)).update(X, Y)
    grid = np.logspace(-3, 1, 9)
    W, lam, table = gcv_solve(stats, CLASSES, grid)
    scale = np.trace(X.T @ X) / DIM
    bounds = [0, CLASSES[0], sum(CLASSES)]
    for h in range(2):
        Yh = Y[:, bounds[h] : bounds[h + 1]]
        for j, g in enumerate(grid):
            H = X @ np.linalg.solve(X.T @ X + g * scale * np.eye(DIM), X.T)  # hat matrix
            n = X.shape[0]
            gcv = np.sum((Yh - H @ Yh) ** 2) / (n * Yh.shape[1]) / (1 - np.trace(H) / n) ** 2
            assert table[h, j] == pytest.approx(gcv, rel=1e-8)
        best = grid[np.argmin(table[h])] * scale
        assert lam[h] == pytest.approx(best)
        ref = np.linalg.solve(X.T @ X + best * np.eye(DIM), X.T @ Yh)
        np.testing.assert_allclose(W[:, bounds[h] : bounds[h + 1]], ref, rtol=1e-8, atol=1e-10)


def test_acil_reg_buffer_is_shared_and_statistics_add() -> None:
    a, b = RandomBuffer(DIM, 96, seed=5), RandomBuffer(DIM, 96, seed=5)
    np.testing.assert_array_equal(a.B, b.B)
    tasks = _tasks([60, 80], seed=3)
    one = ACILReg(DIM, CLASSES, seed=5, expansion=96)
    for X, y in tasks:
        one.fit_task(X, y)
    # Two robots with the shared seed: their buffer statistics sum to the single learner's.
    robots = [ACILReg(DIM, CLASSES, seed=5, expansion=96) for _ in tasks]
    for r, (X, y) in zip(robots, tasks, strict=True):
        r.fit_task(X, y)
    fleet = robots[0].stats + robots[1].stats
    np.testing.assert_allclose(fleet.R, one.stats.R, rtol=1e-12, atol=1e-12)
    pred = one.predict(tasks[0][0])
    assert pred.shape == (60, 2) and one.lambdas is not None and np.all(one.lambdas > 0)


def _drift_tasks(seed: int):
    """Two sessions with disjoint classes and separable means: FT must forget session 1."""
    rng = np.random.default_rng(seed)
    means = rng.standard_normal((6, 32)) * 3
    tasks = []
    for cls in ((0, 1, 2), (3, 4, 5)):
        y = rng.choice(cls, 120)
        X = (means[y] + rng.standard_normal((120, 32))).astype(np.float32)
        tasks.append((X, y))
    return tasks


def test_ft_forgets_replay_remembers_and_both_are_deterministic() -> None:
    tasks = _drift_tasks(seed=4)
    cfg = SGDConfig(hidden=32, epochs=20, lr=0.05)
    results = {}
    for cls in (FineTune, Replay):
        preds = []
        for _ in range(2):
            m = cls(32, 6, seed=7, cfg=cfg)
            for X, y in tasks:
                m.fit_task(X, y)
            preds.append(m.predict(tasks[0][0]))
        np.testing.assert_array_equal(preds[0], preds[1])  # same seed, same output
        results[cls.name] = float(np.mean(preds[0] == tasks[0][1]))
    assert results["FT"] < 0.2  # catastrophic forgetting of session 1
    assert results["Replay"] > 0.8


def test_replay_buffer_is_bounded_and_uniform_sized() -> None:
    r = Replay(32, 6, seed=1, buffer_size=50, cfg=SGDConfig(hidden=8, epochs=1))
    for X, y in _drift_tasks(seed=5):
        r.fit_task(X, y)
    assert r.bx.shape == (50, 32) and r.by.shape == (50, 1) and r.seen == 240


def test_cplanet_heads_share_R_and_combine() -> None:
    rng = np.random.default_rng(6)
    fine = rng.integers(0, 20, 400)
    cells = np.stack([fine // 2, (fine + 1) // 2, fine // 3], axis=1)  # 3 shifted partitions
    classes = tuple(int(c.max()) + 1 for c in cells.T)
    means = rng.standard_normal((20, DIM)) * 2
    X = means[fine] + 0.3 * rng.standard_normal((400, DIM))
    m = CPlanetHeads(DIM, classes, lam=1.0)
    m.fit_task(X, cells)
    for h, c in enumerate(classes):  # each head equals its own single-head solve
        single = Statistics(DIM, c).update(X, cells[:, h]).solve(1.0)
        off = int(np.sum(classes[:h]))
        np.testing.assert_allclose(m.W[:, off : off + c], single, rtol=1e-9, atol=1e-12)
    codebook, fine_ids = codebook_from_labels(cells)
    acc = np.mean(m.predict_fine(X, codebook) == fine_ids)
    assert acc > 0.9


@pytest.mark.parametrize(
    "make",
    [
        lambda: ACIL(DIM, CLASSES),
        lambda: ACILReg(DIM, CLASSES, seed=0, expansion=32),
        lambda: FineTune(DIM, CLASSES, seed=0, cfg=SGDConfig(hidden=8, epochs=1)),
    ],
)
def test_bad_tasks_are_rejected(make) -> None:
    m = make()
    X = np.zeros((4, DIM))
    with pytest.raises(ValueError):
        m.fit_task(X, np.zeros((4, 1), np.int64))  # wrong number of heads
    with pytest.raises(ValueError):
        m.fit_task(X, np.array([[0, 11]] * 4))  # label outside head 2's classes
    with pytest.raises(ValueError):
        m.fit_task(np.full((4, DIM), np.nan), np.zeros((4, 2), np.int64))
    with pytest.raises(ValueError):
        m.fit_task(np.zeros((4, DIM + 1)), np.zeros((4, 2), np.int64))


def test_momentum_sgd_matches_torch_optim_sgd() -> None:
    import torch

    from agents.learning.analytic.sgd import _MomentumSGD
    from agents.learning.mlp import MLP

    cfg = SGDConfig(lr=0.05, momentum=0.9, weight_decay=1e-3)
    ours, ref = (MLP(8, 3, 5, torch.Generator().manual_seed(0)) for _ in range(2))
    opts = (
        _MomentumSGD(list(ours.parameters()), cfg),
        torch.optim.SGD(ref.parameters(), lr=0.05, momentum=0.9, weight_decay=1e-3),
    )
    g = torch.Generator().manual_seed(1)
    X, y = torch.randn(20, 8, generator=g), torch.randint(0, 3, (20,), generator=g)
    for _ in range(5):
        for m, o in zip((ours, ref), opts, strict=True):
            loss = torch.nn.functional.cross_entropy(m(X), y)
            o.zero_grad()
            loss.backward()
            o.step()
    for a, b in zip(ours.parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7)
