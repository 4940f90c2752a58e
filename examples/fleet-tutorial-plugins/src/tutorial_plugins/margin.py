"""Margin membership inference: keep the queries the teacher is most decided about.

A training sample of a classifier tends to get a large gap between its two most probable
classes (the margin P(1) - P(2)); the teacher's answers with the largest margins are taken as
evidence of membership, as Entropy takes its lowest-entropy ones (paper Sec. IV-B).
"""

from __future__ import annotations

import numpy as np

from agents.learning.ccl.base import GeneratedStrategy, ProgramRequest
from agents.learning.ccl.features import random_khot


class MarginStrategy(GeneratedStrategy):
    """Oversampled k-hot reciprocal-rank queries; per class keep the n of largest margin."""

    name = "margin"  # what a scenario writes; the same as the entry point's name
    khot = True  # candidates are k-hot rank rows (compact on the wire), as RR's

    def candidates(self, rng: np.random.Generator, m: int, num_classes: int,
                   req: ProgramRequest) -> np.ndarray:
        return random_khot(rng, m, num_classes, req.k)

    def oversample(self, req: ProgramRequest) -> int:
        return req.oversample  # ask oversample x n candidates per class, keep n

    def score(self, P: np.ndarray) -> np.ndarray:
        top2 = np.sort(P, axis=1)[:, -2:]
        return -(top2[:, 1] - top2[:, 0])  # lowest score is kept first: largest margin
