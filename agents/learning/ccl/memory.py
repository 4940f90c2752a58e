"""A living robot's bounded memory: per class, how it knows the class and the samples it keeps.

The paper's stage rebuilds the classes only the student knows from the student's own model
(I(M), Sec. V-A (5)) and takes every class the teacher knows from the teacher's pseudo-samples.
That is right for its sequence of three teachers who know only what they saw; in a living
fleet, where robots know classes second-hand and meet again and again, it distils each model
from the last one's outputs, round after round, and the fleet collapses (docs/fleet.md,
"Why gossip collapsed"). A `ClassMemory` keeps instead, per class, a bounded set of samples
with their targets and their provenance:

- first-hand classes: the robot's own rows with their labels (`anchor`), never replaced
  (without `anchor` they are rebuilt from the current model at every stage, as I(M) is);
- received samples, `hops` = the teacher's hops + 1: with `provenance`, a class's received
  samples are replaced only by an answer that knows it through fewer hops, topped up to the
  budget by one through as many, and never taken from one that knows it through more;
  without, the newest answer replaces them (the paper's "the teacher describes it").

A new model is distilled from the memory only (never from the old model), and only when
the memory changed: so no model is a copy of a copy of itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .base import PseudoSet

_NONE = np.zeros((0, 0), np.float32)


@dataclass(frozen=True)
class MemoryRule:
    """How a robot keeps what it learns (the scenario's `[living]` keys of the same names)."""

    per_class: int = 40  # samples kept per class (own rows, and received ones, each)
    anchor: bool = True  # own labelled rows are in every distillation (off: own classes are
    # rebuilt from the current model by the strategy, the paper's I(M); the ablation)
    provenance: bool = True  # take a class only from who knows it through fewer hops


@dataclass(frozen=True)
class Kept:
    """The samples kept for one class: dense inputs [m, C], targets [m, C], and whether the
    rows are real samples (a Replay answer) rather than model-made pseudo-samples."""

    X: np.ndarray
    P: np.ndarray
    hops: int
    real: bool


@dataclass
class ClassMemory:
    """Per class: the robot's own rows (first-hand classes) and the received samples."""

    num_classes: int
    rule: MemoryRule
    own: dict[int, Kept] = field(default_factory=dict)
    received: dict[int, Kept] = field(default_factory=dict)

    @classmethod
    def first_hand(cls, X: np.ndarray, y: np.ndarray, num_classes: int, rule: MemoryRule,
                   *, seed: int) -> ClassMemory:
        """The robot's own rows, at most `rule.per_class` per class (a seeded choice), with
        one-hot targets: the labels it trained its first model on."""
        X, y = np.asarray(X, np.float32), np.asarray(y, np.int64)
        rng = np.random.default_rng(seed)
        own = {}
        for c in np.unique(y):
            rows = np.flatnonzero(y == c)
            take = np.sort(rng.permutation(rows)[: rule.per_class])
            P = np.zeros((take.size, num_classes), np.float32)
            P[:, int(c)] = 1.0
            own[int(c)] = Kept(X[take], P, 0, True)
        return cls(num_classes, rule, own)

    def hops(self) -> dict[int, int]:
        """How the robot knows each class it knows: 0 = first-hand, else the received hops."""
        out = {c: k.hops for c, k in self.received.items()}
        out.update({c: 0 for c in self.own})
        return dict(sorted(out.items()))

    def absorb(self, pseudo: PseudoSet, teacher_classes: np.ndarray,
               teacher_hops: Mapping[int, int], *, real: bool) -> ClassMemory | None:
        """The memory after a teacher's answer, or None if the answer changes nothing.

        `teacher_hops` is what the teacher said of each of its classes (a class it did not
        mention counts as first-hand); `real`: the answer's rows are real samples."""
        X = pseudo.X()
        received = dict(self.received)
        changed = False
        for c in np.unique(np.asarray(teacher_classes, np.int64)).tolist():
            rows = np.flatnonzero(pseudo.labels == c)
            if rows.size == 0:
                continue
            h = int(teacher_hops.get(c, 0)) + 1
            new = Kept(X[rows], pseudo.P[rows].astype(np.float32), h, real)
            old = received.get(c)
            if old is None or not self.rule.provenance or h < old.hops:
                received[c] = _cap(new, self.rule.per_class)
                changed = True
            elif h == old.hops and old.X.shape[0] < self.rule.per_class:
                received[c] = _cap(Kept(np.concatenate([old.X, new.X]),
                                        np.concatenate([old.P, new.P]), h,
                                        old.real and real), self.rule.per_class)
                changed = True
        if not changed:
            return None
        return ClassMemory(self.num_classes, self.rule, self.own, received)

    def training_set(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, P) to distil a model from: the own rows (with `anchor`) and every received
        class's samples, in class order."""
        parts = [(c, k) for c, k in self.received.items()]
        if self.rule.anchor:
            parts += list(self.own.items())
        parts.sort(key=lambda ck: (ck[0], ck[1].hops))
        if not parts:
            return np.zeros((0, self.num_classes), np.float32), _NONE
        return (np.concatenate([k.X for _, k in parts]),
                np.concatenate([k.P for _, k in parts]))

    def real_rows(self) -> tuple[np.ndarray, np.ndarray, int]:
        """(X, labels, first-hand count) of the real rows held: own rows first, then the
        received real rows (labelled by the class they were kept for) — what an oracle
        teacher (Replay, Mixup, Prior) may send."""
        own = sorted(self.own.items())
        recv = sorted((c, k) for c, k in self.received.items() if k.real)
        xs = [k.X for _, k in own + recv]
        ys = [np.full(k.X.shape[0], c, np.int64) for c, k in own + recv]
        if not xs:
            return np.zeros((0, self.num_classes), np.float32), np.zeros(0, np.int64), 0
        return np.concatenate(xs), np.concatenate(ys), sum(k.X.shape[0] for _, k in own)

    @property
    def rows(self) -> int:
        """Samples held (the memory's size: bounded by 2 x per_class x classes)."""
        return sum(k.X.shape[0] for k in (*self.own.values(), *self.received.values()))


def _cap(k: Kept, n: int) -> Kept:
    if k.X.shape[0] <= n:
        return k
    return Kept(k.X[:n], k.P[:n], k.hops, k.real)
