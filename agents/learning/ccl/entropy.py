"""Entropy strategy: oversampled RR queries, keep the N of lowest CPM entropy H (Sec. IV-B)."""

from __future__ import annotations

import numpy as np

from .base import ProgramRequest
from .features import entropy
from .rr import RRStrategy


class EntropyStrategy(RRStrategy):
    """Generate `oversample` x as many RR candidates; per class keep the n lowest-entropy ones.

    Low H(P(y|x)) is taken as evidence of membership in the teacher's training set.
    """

    name = "entropy"

    def oversample(self, req: ProgramRequest) -> int:
        return req.oversample

    def score(self, P: np.ndarray) -> np.ndarray | None:
        return entropy(P)
