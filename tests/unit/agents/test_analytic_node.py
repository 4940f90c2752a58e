"""DSI nodes + Aggregator over an unreliable link: duplicates, re-sends, losses (cumulative)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.analytic import Aggregator, Statistics, entropy, one_hot
from agents.learning.analytic.node import DsiNode

DIM, CLASSES, LAM = 40, 5, 0.7


def _batches(robots: int, per: int, seed: int):
    rng = np.random.default_rng(seed)
    return [
        [(rng.standard_normal((per, DIM)), rng.integers(0, CLASSES, per)) for _ in range(3)]
        for _ in range(robots)
    ]


def test_delta_fleet_with_duplicates_equals_pooled() -> None:
    data = _batches(5, 12, seed=1)
    nodes = [DsiNode(f"r{k}", DIM, CLASSES) for k in range(5)]
    agg = Aggregator(DIM, CLASSES)
    rng = np.random.default_rng(2)
    for step in range(3):
        for node, batches in zip(nodes, data, strict=True):
            node.observe_labels(*batches[step])
            msg = node.flush()
            for _ in range(1 + rng.integers(0, 3)):  # delivered 1..3 times
                agg.add(node.robot, msg.seq, msg)
    X = np.concatenate([b[0] for r in data for b in r])
    y = np.concatenate([b[1] for r in data for b in r])
    pooled = Statistics(DIM, CLASSES).update(X, one_hot(y, CLASSES))
    np.testing.assert_allclose(agg.solve(LAM), pooled.solve(LAM), rtol=1e-10, atol=1e-12)
    assert agg.accepted == 15 and nodes[0].flush() is None


def test_cumulative_fleet_survives_lost_messages() -> None:
    data = _batches(3, 30, seed=3)
    nodes = [DsiNode(f"r{k}", DIM, CLASSES, mode="cumulative") for k in range(3)]
    agg = Aggregator(DIM, CLASSES, mode="cumulative")
    for step in range(3):
        for node, batches in zip(nodes, data, strict=True):
            node.observe_labels(*batches[step])
            msg = node.flush()
            if step != 1:  # every seq 1 is lost
                agg.add(node.robot, msg.seq, msg)
    X = np.concatenate([b[0] for r in data for b in r])
    y = np.concatenate([b[1] for r in data for b in r])
    pooled = Statistics(DIM, CLASSES).update(X, one_hot(y, CLASSES))
    np.testing.assert_allclose(agg.solve(LAM), pooled.solve(LAM), rtol=1e-10, atol=1e-12)


def test_teacher_filter_and_bad_input() -> None:
    rng = np.random.default_rng(4)
    X = rng.standard_normal((50, DIM))
    P = np.full((50, CLASSES), 1.0 / CLASSES)  # H = log 5 = 1.61: rejected
    P[:25] = 0.01
    P[np.arange(25), rng.integers(0, CLASSES, 25)] = 0.96  # H = 0.22: admitted
    assert np.all(entropy(P[:25]) < 0.5) and np.all(entropy(P[25:]) > 0.5)
    node = DsiNode("r0", DIM, CLASSES, tau=0.5)
    assert node.observe_teacher(X, P) == 25  # confident half admitted
    assert node.rejected == 25
    before = node.history.R
    with pytest.raises(ValueError):
        node.observe_teacher(np.full((3, DIM), np.nan), P[:3])
    with pytest.raises(ValueError):
        node.observe_labels(X[:3], np.array([0, 1, CLASSES]))
    np.testing.assert_array_equal(node.history.R, before)
    assert node.history.count == 25 and node.pending.count == 25
