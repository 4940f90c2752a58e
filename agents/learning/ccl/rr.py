"""RR strategy: sparse k-hot reciprocal-rank queries f^RR(u/||u||_1) (paper Sec. IV-B, V-A (7))."""

from __future__ import annotations

import numpy as np

from .base import GeneratedStrategy, ProgramRequest
from .features import random_khot


class RRStrategy(GeneratedStrategy):
    """k-hot RR queries in generation order, labelled by the teacher's argmax, n per class."""

    name = "rr"
    khot = True

    def candidates(self, rng: np.random.Generator, m: int, num_classes: int,
                   req: ProgramRequest) -> np.ndarray:
        return random_khot(rng, m, num_classes, req.k)
