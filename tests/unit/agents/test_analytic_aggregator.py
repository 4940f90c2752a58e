"""Aggregator: exactly-once sums keyed by (robot, seq), both modes, rejection without change."""

from __future__ import annotations

import numpy as np
import pytest
from msgspec.structs import replace

from agents.learning.analytic import Aggregator, Statistics, StatsValidationError, one_hot

DIM, CLASSES, LAM = 48, 6, 0.3


def _chunks(n_robots: int, per: int, seed: int):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n_robots * per, DIM))
    Y = one_hot(rng.integers(0, CLASSES, n_robots * per), CLASSES)
    return X, Y


def test_delta_mode_duplicates_and_resends_change_nothing() -> None:
    X, Y = _chunks(4, 60, seed=1)
    agg = Aggregator(DIM, CLASSES)
    msgs = []
    for k in range(4):
        for seq in range(3):  # three increments per robot
            rows = slice(60 * k + 20 * seq, 60 * k + 20 * (seq + 1))
            msgs.append((f"r{k}", seq, Statistics(DIM, CLASSES).update(X[rows], Y[rows])))
    for robot, seq, s in msgs:
        assert agg.add(robot, seq, s.to_message())
    W = agg.solve(LAM)
    for robot, seq, s in msgs[::2]:  # duplicates and re-sends, as message or object
        assert not agg.add(robot, seq, s.to_message())
        assert not agg.add(robot, seq, s)
    np.testing.assert_array_equal(agg.solve(LAM), W)
    assert agg.count == 240 and agg.accepted == 12 and agg.duplicates == 12
    pooled = Statistics(DIM, CLASSES, keep_raw=False).update(X, Y)
    np.testing.assert_allclose(W, pooled.solve(LAM), rtol=1e-10, atol=1e-12)
    assert agg.robots() == ["r0", "r1", "r2", "r3"]


def test_conflicting_resend_and_bad_message_are_rejected_without_change() -> None:
    X, Y = _chunks(2, 30, seed=2)
    agg = Aggregator(DIM, CLASSES)
    a = Statistics(DIM, CLASSES).update(X[:30], Y[:30]).to_message()
    b = Statistics(DIM, CLASSES).update(X[30:], Y[30:]).to_message()
    agg.add("r0", 0, a)
    before = agg.total
    with pytest.raises(ValueError, match="conflicting"):
        agg.add("r0", 0, b)
    bad = replace(b, count=b.count + 1)  # more samples than its bytes hold
    with pytest.raises(StatsValidationError):
        agg.add("r1", 0, bad)
    with pytest.raises(StatsValidationError):
        agg.add("r1", 0, Statistics(DIM + 1, CLASSES))
    with pytest.raises(ValueError):
        agg.add("", 0, b)
    with pytest.raises(ValueError):
        agg.add("r1", -1, b)
    np.testing.assert_array_equal(agg.total.R, before.R)
    assert agg.add("r1", 0, b)  # the key was not burnt by the rejected message


def test_cumulative_mode_newest_snapshot_wins() -> None:
    X, Y = _chunks(2, 90, seed=3)
    agg = Aggregator(DIM, CLASSES, mode="cumulative")
    for k in range(2):
        snap = Statistics(DIM, CLASSES)
        snaps = []
        for seq in range(3):
            rows = slice(90 * k + 30 * seq, 90 * k + 30 * (seq + 1))
            snap = snap + Statistics(DIM, CLASSES).update(X[rows], Y[rows])
            snaps.append(snap.to_message())
        agg.add(f"r{k}", 0, snaps[0])
        agg.add(f"r{k}", 2, snaps[2])  # seq 1 lost; seq 2 carries everything
        assert not agg.add(f"r{k}", 1, snaps[1])  # late and stale: ignored
    pooled = Statistics(DIM, CLASSES, keep_raw=False).update(X, Y)
    assert agg.count == 180
    np.testing.assert_allclose(agg.solve(LAM), pooled.solve(LAM), rtol=1e-10, atol=1e-12)


def test_pending_raw_increments_flush_in_batches(monkeypatch) -> None:
    monkeypatch.setattr(Aggregator, "PENDING_ROWS", 25)
    X, Y = _chunks(1, 200, seed=4)
    agg = Aggregator(DIM, CLASSES)
    for seq in range(20):  # 10-row raw messages: flushed every 3rd message and at the end
        msg = Statistics(DIM, CLASSES).update(
            X[10 * seq : 10 * seq + 10], Y[10 * seq : 10 * seq + 10]
        )
        assert msg.is_raw
        agg.add("r0", seq, msg.to_message())
        assert agg.count == 10 * (seq + 1)
    pooled = Statistics(DIM, CLASSES, keep_raw=False).update(X, Y)
    np.testing.assert_allclose(agg.total.R, pooled.R, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(agg.solve(LAM), pooled.solve(LAM), rtol=1e-10, atol=1e-12)
