"""Statistics: pooled ridge equality, any split, few samples, zero forgetting, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Ridge

from agents.learning.analytic import Statistics, StatsValidationError, one_hot

DIM, CLASSES, LAM = 96, 12, 0.5


def _data(n: int, seed: int, dim: int = DIM, classes: int = CLASSES):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, dim))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    y = rng.integers(0, classes, n)
    return X, one_hot(y, classes)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _sklearn_W(X: np.ndarray, Y: np.ndarray, lam: float) -> np.ndarray:
    return Ridge(alpha=lam, fit_intercept=False, solver="cholesky").fit(X, Y).coef_.T


@pytest.mark.parametrize("robots", [1, 2, 7, 50])
def test_fleet_sum_equals_pooled_ridge(robots: int) -> None:
    X, Y = _data(600, seed=robots)
    rng = np.random.default_rng(100 + robots)
    cuts = np.sort(rng.choice(np.arange(1, 600), robots - 1, replace=False))
    parts = np.split(rng.permutation(600), cuts)
    local = [Statistics(DIM, CLASSES).update(X[p], Y[p]) for p in parts]
    total = local[0]
    for s in local[1:]:
        total = total + s
    assert total.count == 600
    assert _rel(total.solve(LAM), _sklearn_W(X, Y, LAM)) < 1e-9


def test_robots_with_fewer_samples_than_dim() -> None:
    # 30 robots of 5 samples each (5 << dim = 96): every local R is singular, the sum is not.
    X, Y = _data(150, seed=3)
    total = Statistics(DIM, CLASSES)
    for k in range(30):
        s = Statistics(DIM, CLASSES).update(X[5 * k : 5 * k + 5], Y[5 * k : 5 * k + 5])
        assert np.linalg.matrix_rank(s.R) <= 5
        total = total + s
    assert _rel(total.solve(LAM), _sklearn_W(X, Y, LAM)) < 1e-9
    # The paper's per-robot lambda I would sum to 30 lambda: measurably different.
    W_paper = np.linalg.solve(total.R + 30 * LAM * np.eye(DIM), total.Q)
    assert _rel(W_paper, _sklearn_W(X, Y, LAM)) > 1e-3


def test_zero_forgetting_sessions_equal_batch() -> None:
    X, Y = _data(800, seed=4)
    s = Statistics(DIM, CLASSES)
    for chunk in np.array_split(np.arange(800), 25):  # 25 sessions in date order
        s.update(X[chunk], Y[chunk])
    batch = Statistics(DIM, CLASSES, keep_raw=False).update(X, Y)
    assert _rel(s.solve(LAM), batch.solve(LAM)) < 1e-12
    assert _rel(s.solve(LAM), _sklearn_W(X, Y, LAM)) < 1e-9


def test_soft_labels_and_int_labels() -> None:
    rng = np.random.default_rng(5)
    X = rng.standard_normal((200, DIM))
    P = rng.dirichlet(np.ones(CLASSES), 200)
    s = Statistics(DIM, CLASSES).update(X, P)
    assert _rel(s.solve(LAM), _sklearn_W(X, P, LAM)) < 1e-9
    y = rng.integers(0, CLASSES, 200)
    a = Statistics(DIM, CLASSES).update(X, y)
    b = Statistics(DIM, CLASSES).update(X, one_hot(y, CLASSES))
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_allclose(s.yy, np.sum(P * P, axis=0), rtol=1e-12)


def test_raw_mode_switches_to_dense_and_keeps_sums() -> None:
    X, Y = _data(400, seed=6)
    s = Statistics(DIM, CLASSES)
    s.update(X[:10], Y[:10])
    assert s.is_raw
    s.update(X[10:], Y[10:])  # 400 rows of 96 float64 cost more than the triangle: dense
    assert not s.is_raw
    dense = Statistics(DIM, CLASSES, keep_raw=False).update(X, Y)
    assert _rel(s.R, dense.R) < 1e-13 and _rel(s.Q, dense.Q) < 1e-13
    np.testing.assert_array_equal(s.R, s.R.T)


@pytest.mark.parametrize(
    ("X", "Y", "code"),
    [
        (np.full((3, DIM), np.nan), np.zeros((3, CLASSES)), "non_finite"),
        (np.zeros((3, DIM)), np.full((3, CLASSES), np.inf), "non_finite"),
        (np.zeros((3, DIM + 1)), np.zeros((3, CLASSES)), "shape"),
        (np.zeros((3, DIM)), np.zeros((4, CLASSES)), "shape"),
        (np.zeros((3, DIM)), np.zeros((3, CLASSES - 1)), "shape"),
        (np.zeros(DIM), np.zeros((1, CLASSES)), "shape"),
        (np.zeros((3, DIM)), np.array([0, 1, CLASSES]), "shape"),
    ],
)
def test_bad_update_raises_and_changes_nothing(X, Y, code) -> None:
    Xg, Yg = _data(20, seed=7)
    for keep_raw in (True, False):
        s = Statistics(DIM, CLASSES, keep_raw=keep_raw).update(Xg, Yg)
        R0, Q0, n0 = s.R, s.Q, s.count
        with pytest.raises(StatsValidationError) as e:
            s.update(X, Y)
        assert e.value.code == code
        assert s.count == n0
        np.testing.assert_array_equal(s.R, R0)
        np.testing.assert_array_equal(s.Q, Q0)


def test_bad_dtype_and_merge_shape() -> None:
    s = Statistics(DIM, CLASSES)
    with pytest.raises(TypeError):
        s.update(np.array([["a"] * DIM]), np.zeros((1, CLASSES)))
    with pytest.raises(StatsValidationError) as e:
        _ = s + Statistics(DIM, CLASSES + 1)
    assert e.value.code == "shape"
    with pytest.raises(ValueError):
        Statistics(0, CLASSES)
    with pytest.raises(ValueError):
        s.solve(-1.0)
    with pytest.raises(ValueError, match="not positive definite"):
        s.solve(0.0)  # R = 0 without regularisation


def test_from_sums_rejects_every_kind_of_bad_statistics() -> None:
    X, Y = _data(50, seed=8)
    good = Statistics(DIM, CLASSES).update(X, Y)
    R, Q, n, yy = good.R, good.Q, good.count, good.yy
    Statistics.from_sums(R, Q, n, yy)  # accepted
    asym = R.copy()
    asym[0, 1] += 1e-3
    notpsd = R - 2.0 * np.outer(np.ones(DIM), np.ones(DIM)) / DIM * 10
    nan = R.copy()
    nan[3, 3] = np.nan
    cases = [
        ((nan, Q, n, yy), "non_finite"),
        ((R, np.full_like(Q, np.inf), n, yy), "non_finite"),
        ((asym, Q, n, yy), "asymmetric"),
        ((notpsd, Q, n, yy), "not_psd"),
        ((R[:, :-1], Q, n, yy), "shape"),
        ((R, Q[:-1], n, yy), "shape"),
        ((R, Q, -1, yy), "count"),
        ((R, Q, 2.5, yy), "count"),
        ((R, Q, 0, yy), "count"),  # zero samples but non-zero sums: inconsistent
        ((R, Q, n, -np.ones(CLASSES)), "not_psd"),
        ((R, Q, n, np.ones(CLASSES + 1)), "shape"),
    ]
    for args, code in cases:
        with pytest.raises(StatsValidationError) as e:
            Statistics.from_sums(*args)
        assert e.value.code == code, (code, e.value)
