"""Query-program interface: requests, the teacher's black box, pseudo-sets, per-class picks.

A request is the protocol's `ProgramRequest` body (protocol.ccl): the same typed value the
student builds, the wire carries and the teacher's program reads.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from agents.learning.mlp import MLP, predict_proba
from protocol.ccl import ProgramRequest

from .features import khot_to_dense

__all__ = ["GeneratedStrategy", "ProgramRequest", "PseudoSet", "Strategy", "TeacherState",
           "finish", "generate_until", "restricted_argmax", "select_per_class"]

@dataclass
class TeacherState:
    """What a teacher holds: the black-box model, its known classes, optionally a replay buffer.

    Programs may only call `query` (the black box) and read `classes`; oracle strategies
    (Replay, Mixup) also read `replay_X`/`replay_y`. `queries` counts model evaluations.
    """

    model: MLP
    classes: np.ndarray
    num_classes: int
    replay_X: np.ndarray | None = None
    replay_y: np.ndarray | None = None
    queries: int = 0
    # Rows of replay_X from this index on are real samples the teacher holds second-hand
    # (a living-fleet robot keeps the replay rows it received); None: every row is its own.
    replay_first_hand: int | None = None

    def __post_init__(self) -> None:
        cl = np.unique(np.asarray(self.classes, dtype=np.int64))
        if cl.size == 0 or cl.min() < 0 or cl.max() >= self.num_classes:
            raise ValueError(
                f"teacher classes must be non-empty and lie in [0, {self.num_classes})")
        self.classes = cl
        if (self.replay_X is None) != (self.replay_y is None):
            raise ValueError("replay_X and replay_y must be given together")

    def query(self, X: np.ndarray) -> np.ndarray:
        """The black box: dense queries [m, C] -> CPMs [m, C]."""
        self.queries += int(X.shape[0])
        return predict_proba(self.model, X)

    def query_khot(self, idx: np.ndarray) -> np.ndarray:
        return self.query(khot_to_dense(idx, self.num_classes))


@dataclass
class PseudoSet:
    """Pseudo-samples {(x, P(y|x))}: k-hot rows first, then dense rows; P and labels cover both.

    labels[i] is the known class sample i was selected for; shortfall maps class -> how many
    of the requested n it lacks; queries = teacher model evaluations spent.
    """

    num_classes: int
    x_khot: np.ndarray  # int64 [a, k] rank indices (RR value 1/rank implied)
    x_dense: np.ndarray  # float32 [b, C]
    P: np.ndarray  # float32 [a + b, C]
    labels: np.ndarray  # int64 [a + b]
    shortfall: dict[int, int] = field(default_factory=dict)
    queries: int = 0

    def __post_init__(self) -> None:
        a, b = self.x_khot.shape[0], self.x_dense.shape[0]
        if self.x_khot.ndim != 2 or self.x_dense.ndim != 2:
            raise ValueError("x_khot and x_dense must be 2-D")
        if b and self.x_dense.shape[1] != self.num_classes:
            raise ValueError(f"x_dense must have {self.num_classes} columns")
        if self.P.shape != (a + b, self.num_classes) or self.labels.shape != (a + b,):
            raise ValueError(f"P/labels must cover {a + b} samples, got {self.P.shape}, "
                             f"{self.labels.shape}")

    @property
    def n(self) -> int:
        return int(self.P.shape[0])

    def X(self) -> np.ndarray:
        """All x as dense model inputs [n, C] (k-hot rows expanded to 1/rank values)."""
        parts = []
        if self.x_khot.shape[0]:
            parts.append(khot_to_dense(self.x_khot, self.num_classes))
        if self.x_dense.shape[0]:
            parts.append(self.x_dense.astype(np.float32))
        return np.concatenate(parts) if parts else np.zeros((0, self.num_classes), np.float32)

    def per_class(self) -> dict[int, int]:
        cl, cnt = np.unique(self.labels, return_counts=True)
        return {int(c): int(m) for c, m in zip(cl, cnt, strict=True)}

    @staticmethod
    def empty(num_classes: int, k: int = 10) -> PseudoSet:
        return PseudoSet(num_classes, np.zeros((0, k), np.int64),
                         np.zeros((0, num_classes), np.float32),
                         np.zeros((0, num_classes), np.float32), np.zeros(0, np.int64))

    def concat(self, other: PseudoSet) -> PseudoSet:
        """Union of two sets (k-hot rows of both first, then dense rows of both)."""
        if other.num_classes != self.num_classes:
            raise ValueError("cannot concatenate pseudo-sets over different class sets")
        a1, a2 = self.x_khot.shape[0], other.x_khot.shape[0]
        if a1 and a2 and self.x_khot.shape[1] != other.x_khot.shape[1]:
            raise ValueError("cannot concatenate k-hot rows with different k")
        kh = self.x_khot if a1 else other.x_khot
        if a1 and a2:
            kh = np.concatenate([self.x_khot, other.x_khot])
        s1, s2 = self.split_rows(), other.split_rows()
        P = np.concatenate([s1[0][0], s2[0][0], s1[1][0], s2[1][0]])
        lab = np.concatenate([s1[0][1], s2[0][1], s1[1][1], s2[1][1]])
        sf = dict(self.shortfall)
        for c, m in other.shortfall.items():
            sf[c] = sf.get(c, 0) + m
        return PseudoSet(self.num_classes, kh, np.concatenate([self.x_dense, other.x_dense]),
                         P, lab, sf, self.queries + other.queries)

    def split_rows(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """((P, labels) of the k-hot rows, (P, labels) of the dense rows)."""
        a = self.x_khot.shape[0]
        return (self.P[:a], self.labels[:a]), (self.P[a:], self.labels[a:])


class Strategy(ABC):
    """One query strategy (paper Sec. IV-B). Teacher-side strategies implement `run`."""

    name: ClassVar[str]
    oracle: ClassVar[bool] = False  # reads the teacher's replay buffer (not black-box)
    student_side: ClassVar[bool] = False  # queries are made by the student (Prior)

    @abstractmethod
    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        """Produce n pseudo-samples per teacher class (or report the shortfall)."""


def restricted_argmax(P: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Label each CPM by its most probable class among `classes` (the known ones)."""
    return classes[np.argmax(P[:, classes], axis=1)]


def select_per_class(
    P: np.ndarray,
    classes: np.ndarray,
    n: int,
    score: np.ndarray | None = None,
    topup: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Choose n candidates per known class -> (candidate indices, labels).

    Step 1: each candidate votes for its restricted argmax class; per class keep the n with the
    lowest `score` (generation order if None). Step 2 (top-up): a class with fewer than n
    winners takes the unused candidates of highest P(c|x). Classes are served in ascending id.
    """
    lab = restricted_argmax(P, classes)
    order = np.arange(P.shape[0]) if score is None else np.argsort(score, kind="stable")
    used = np.zeros(P.shape[0], bool)
    chosen: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    short: dict[int, int] = {}
    for c in classes:
        win = order[lab[order] == c][:n]
        used[win] = True
        chosen.append(win)
        if win.size < n:
            short[int(c)] = n - win.size
    if topup:
        for i, c in enumerate(classes):
            need = short.get(int(c), 0)
            if need:
                cand = np.flatnonzero(~used)
                extra = cand[np.argsort(-P[cand, c], kind="stable")[:need]]
                used[extra] = True
                chosen[i] = np.concatenate([chosen[i], extra])
    for i, c in enumerate(classes):
        labels.append(np.full(chosen[i].size, c, np.int64))
    return np.concatenate(chosen).astype(np.int64), np.concatenate(labels)


def generate_until(
    gen: Callable[[np.random.Generator, int], np.ndarray],
    ask: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    classes: np.ndarray,
    need_per_class: int,
    round_size: int,
    max_rounds: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Generate candidate rounds until every class has `need_per_class` argmax winners.

    Returns all candidates and their CPMs; stops after `max_rounds` rounds regardless.
    """
    xs, ps = [], []
    counts = np.zeros(classes.size, np.int64)
    for _ in range(max_rounds):
        x = gen(rng, round_size)
        p = ask(x)
        xs.append(x)
        ps.append(p)
        lab = np.argmax(p[:, classes], axis=1)
        counts += np.bincount(lab, minlength=classes.size)
        if counts.min() >= need_per_class:
            break
    return np.concatenate(xs), np.concatenate(ps)


def finish(
    teacher: TeacherState,
    x: np.ndarray,
    P: np.ndarray,
    chosen: np.ndarray,
    labels: np.ndarray,
    n: int,
    khot: bool,
    queries: int,
) -> PseudoSet:
    """Package chosen candidates as a PseudoSet with its per-class shortfall."""
    C = teacher.num_classes
    cnt = {int(c): int((labels == c).sum()) for c in teacher.classes}
    short = {c: n - m for c, m in cnt.items() if m < n}
    if khot:
        kh, de = x[chosen], np.zeros((0, C), np.float32)
    else:
        kh, de = np.zeros((0, 10), np.int64), x[chosen].astype(np.float32)
    return PseudoSet(C, kh, de, P[chosen].astype(np.float32), labels, short, queries)



class GeneratedStrategy(Strategy):
    """A black-box program (US, RR, Entropy): rounds of generated candidates until every
    teacher class has enough argmax winners (`generate_until`), then n kept per class.

    A strategy says what it generates (`candidates`: k-hot rank rows if `khot`, else dense
    rows), how many candidates per kept sample (`oversample`) and what it keeps by (`score`,
    lowest first; None: generation order).
    """

    khot: ClassVar[bool]

    @abstractmethod
    def candidates(self, rng: np.random.Generator, m: int, num_classes: int,
                   req: ProgramRequest) -> np.ndarray:
        """m candidate queries."""

    def oversample(self, req: ProgramRequest) -> int:
        return 1

    def score(self, P: np.ndarray) -> np.ndarray | None:
        return None

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        C, K = teacher.num_classes, teacher.classes.size
        over = self.oversample(req)
        q0 = teacher.queries
        x, P = generate_until(lambda r, m: self.candidates(r, m, C, req),
                              teacher.query_khot if self.khot else teacher.query, rng,
                              teacher.classes, req.n * over, req.n * K * over, req.max_rounds)
        chosen, labels = select_per_class(P, teacher.classes, req.n, score=self.score(P))
        return finish(teacher, x, P, chosen, labels, req.n, self.khot, teacher.queries - q0)
