"""The per-class top-n rule of the query programs (select_per_class), on rows picked by hand."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from agents.learning.ccl.base import ProgramRequest, TeacherState, finish, select_per_class
from agents.learning.ccl.features import entropy, khot_to_dense
from agents.learning.ccl.registry import get_strategy
from agents.learning.ccl.replay import replay_rows

# Known classes 1 and 3 of C = 4 (0 and 2 are not the teacher's). Each row's restricted argmax
# (its label among the known classes) and score, by hand:
P = np.array([
    [0.10, 0.50, 0.10, 0.30],  # r0 -> 1, score 0.5
    [0.10, 0.20, 0.10, 0.60],  # r1 -> 3, score 0.9
    [0.05, 0.60, 0.05, 0.30],  # r2 -> 1, score 0.1
    [0.70, 0.10, 0.15, 0.05],  # r3 -> 1 (class 0 is larger, but not known), score 0.05
    [0.10, 0.45, 0.05, 0.40],  # r4 -> 1, score 0.3; the best P(3|x) after r1
    [0.30, 0.25, 0.30, 0.15],  # r5 -> 1, score 0.7
])
CLASSES = np.array([1, 3])
SCORE = np.array([0.5, 0.9, 0.1, 0.05, 0.3, 0.7])


def _pairs(chosen: np.ndarray, labels: np.ndarray) -> list[tuple[int, int]]:
    return list(zip(chosen.tolist(), labels.tolist(), strict=True))


def test_labels_are_the_argmax_among_the_known_classes_only() -> None:
    chosen, labels = select_per_class(P, CLASSES, 6, topup=False)
    assert _pairs(chosen, labels) == [(0, 1), (2, 1), (3, 1), (4, 1), (5, 1), (1, 3)]


def test_lowest_score_n_per_class_then_top_up_by_probability() -> None:
    # Class 1: winners r0 r2 r3 r4 r5, the two lowest scores are r3 (0.05) and r2 (0.1).
    # Class 3: one winner (r1), topped up with the unused row of highest P(3|x): r4 (0.40).
    chosen, labels = select_per_class(P, CLASSES, 2, score=SCORE)
    assert _pairs(chosen, labels) == [(3, 1), (2, 1), (1, 3), (4, 3)]


def test_generation_order_without_a_score() -> None:
    # Class 1 keeps its first two winners r0, r2; class 3 tops up from r3 r4 r5: r4.
    chosen, labels = select_per_class(P, CLASSES, 2)
    assert _pairs(chosen, labels) == [(0, 1), (2, 1), (1, 3), (4, 3)]


@pytest.mark.parametrize(("n", "expected"), [
    (1, [(3, 1), (1, 3)]),
    (2, [(3, 1), (2, 1), (1, 3)]),
    (3, [(3, 1), (2, 1), (4, 1), (1, 3)]),
    (5, [(3, 1), (2, 1), (4, 1), (0, 1), (5, 1), (1, 3)]),
    (6, [(3, 1), (2, 1), (4, 1), (0, 1), (5, 1), (1, 3)]),  # fewer winners than n: all of them
])
def test_exactly_n_per_class_without_top_up(n: int, expected: list[tuple[int, int]]) -> None:
    chosen, labels = select_per_class(P, CLASSES, n, score=SCORE, topup=False)
    assert _pairs(chosen, labels) == expected


def test_equal_scores_keep_generation_order() -> None:
    P3 = np.tile([0.0, 1.0, 0.0, 0.0], (4, 1))  # four winners of class 1
    chosen, _ = select_per_class(P3, np.array([1]), 3, score=np.array([0.2, 0.2, 0.1, 0.2]))
    assert chosen.tolist() == [2, 0, 1]


def test_top_up_serves_classes_in_ascending_id_and_never_reuses_a_row() -> None:
    # Every row wins class 0. Classes 1 and 2 top up from the unused rows r1, r2: class 1 goes
    # first and takes r1 (P(1) 0.26 > 0.25), although r1 is also class 2's best (0.24 > 0.20).
    Pt = np.array([[0.60, 0.20, 0.20], [0.50, 0.26, 0.24], [0.55, 0.25, 0.20]])
    chosen, labels = select_per_class(Pt, np.array([0, 1, 2]), 1)
    assert _pairs(chosen, labels) == [(0, 0), (1, 1), (2, 2)]
    # Too few unused rows: the top-up stops there, and `finish` reports what is missing.
    chosen, labels = select_per_class(Pt, np.array([0, 1, 2]), 2)
    assert _pairs(chosen, labels) == [(0, 0), (1, 0), (2, 1)]
    teacher = TeacherState(None, np.array([0, 1, 2]), 3)  # type: ignore[arg-type]
    ps = finish(teacher, Pt.astype(np.float32), Pt, chosen, labels, 2, False, 0)
    assert ps.per_class() == {0: 2, 1: 1} and ps.shortfall == {1: 1, 2: 2}


def test_no_top_up_leaves_the_short_class_short() -> None:
    chosen, labels = select_per_class(P, CLASSES, 2, score=SCORE, topup=False)
    assert _pairs(chosen, labels) == [(3, 1), (2, 1), (1, 3)]


def test_replay_picks_at_most_n_distinct_rows_of_each_class() -> None:
    y = np.array([1, 1, 3, 1, 1, 1, 2])
    X = np.arange(7, dtype=np.float32)[:, None] * np.ones((1, 4), np.float32)
    teacher = TeacherState(None, CLASSES, 4, X, y)  # type: ignore[arg-type]
    i, lr = replay_rows(teacher, 2, np.random.default_rng(0))
    rows = X[i][:, 0].astype(int).tolist()
    assert lr.tolist() == [1, 1, 3] and len(set(rows)) == 3
    assert all(y[r] == c for r, c in zip(rows, lr.tolist(), strict=True))


# ------------------------------------------------- the strategies apply the rule as stated


@dataclass
class _Recorded(TeacherState):
    """A deterministic black box that remembers every candidate it answered."""

    seen_x: list[np.ndarray] = field(default_factory=list)
    seen_p: list[np.ndarray] = field(default_factory=list)

    def query(self, X: np.ndarray) -> np.ndarray:
        self.queries += int(X.shape[0])
        logits = np.asarray(X, np.float64) @ _W / 0.2
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        p = (p / p.sum(axis=1, keepdims=True)).astype(np.float32)
        self.seen_x.append(np.asarray(X, np.float32))
        self.seen_p.append(p)
        return p


C = 20
_W = np.random.default_rng(7).standard_normal((C, C))
KNOWN = np.array([2, 5, 11, 17])


def _by_hand(P: np.ndarray, classes: np.ndarray, n: int,
             score: np.ndarray | None) -> dict[int, list[int]]:
    """The rule as docs/ccl.md states it, written with sorted() instead of argsort."""
    lab = classes[np.argmax(P[:, classes], axis=1)]
    key = (lambda i: (score[i], i)) if score is not None else (lambda i: i)
    picks = {int(c): sorted(np.flatnonzero(lab == c).tolist(), key=key)[:n] for c in classes}
    used = {i for rows in picks.values() for i in rows}
    for c in sorted(picks):  # top-up, ascending class id, best P(c|x) first, once each
        spare = sorted(set(range(P.shape[0])) - used, key=lambda i: (-P[i, c], i))
        extra = spare[:n - len(picks[c])]
        picks[c] += extra
        used |= set(extra)
    return picks


@pytest.mark.parametrize("name", ["rr", "us", "entropy", "boundary", "ccrr"])
def test_each_strategy_keeps_the_first_or_lowest_entropy_n_winners(name: str) -> None:
    n = 3
    teacher = _Recorded(None, KNOWN, C)  # type: ignore[arg-type]
    req = ProgramRequest(name, n, k=5, seed=4, oversample=3, student_classes=(0, 1))
    ps = get_strategy(name).run(req, teacher)
    X, Pc = np.concatenate(teacher.seen_x), np.concatenate(teacher.seen_p)
    where: dict[bytes, int] = {}
    for i, row in enumerate(X):
        where.setdefault(row.tobytes(), i)
    kept = [where[row.astype(np.float32).tobytes()] for row in ps.X()]
    scored = name in ("entropy", "boundary", "ccrr")
    expected = _by_hand(Pc, KNOWN, n, entropy(Pc) if scored else None)
    assert ps.shortfall == {} and ps.per_class() == {int(c): n for c in KNOWN}
    for c in KNOWN:
        got = [k for k, lb in zip(kept, ps.labels.tolist(), strict=True) if lb == c]
        assert got == expected[int(c)], (name, int(c))
    np.testing.assert_array_equal(ps.P, Pc[kept])
    if name != "us":
        np.testing.assert_array_equal(khot_to_dense(ps.x_khot, C), X[kept])


def test_the_hand_written_rule_agrees_with_the_hand_picked_rows() -> None:
    assert _by_hand(P, CLASSES, 2, SCORE) == {1: [3, 2], 3: [1, 4]}
    assert _by_hand(P, CLASSES, 2, None) == {1: [0, 2], 3: [1, 4]}
