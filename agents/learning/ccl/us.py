"""US strategy: L1-normalised uniform queries (paper Sec. IV-B, eq. x_i = u_i / ||u_i||_1)."""

from __future__ import annotations

import numpy as np

from .base import GeneratedStrategy, ProgramRequest
from .features import uniform_simplex


class UniformStrategy(GeneratedStrategy):
    """Dense uniform simplex queries, labelled by the teacher's argmax, n kept per class."""

    name = "us"
    khot = False

    def candidates(self, rng: np.random.Generator, m: int, num_classes: int,
                   req: ProgramRequest) -> np.ndarray:
        return uniform_simplex(rng, m, num_classes)
