"""Mixup oracle: R replay samples per class plus N - R RR/Entropy samples (Sec. IV-B eq. Mixup)."""

from __future__ import annotations

import numpy as np
from msgspec.structs import replace

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState, finish
from .entropy import EntropyStrategy
from .replay import replay_answer
from .rr import RRStrategy


class MixupStrategy(Strategy):
    """x_i ~ T^Replay for i <= R, T^{RR/Entropy} for R < i <= N (per class).

    If the buffer holds fewer than R samples of a class, the missing replay slots are filled
    by the base strategy too, so the class still reaches N.
    """

    name = "mixup"  # the base comes from the request (`base`, default "rr")
    oracle = True
    fixed_base: str = ""  # the named variants below fix their base whatever the request says

    def run(self, req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
        rng = np.random.default_rng(req.seed)
        q0 = teacher.queries
        r = min(req.r, req.n)
        Xr, Pr, lr = replay_answer(teacher, r, rng) if r else (
            np.zeros((0, teacher.num_classes), np.float32),
            np.zeros((0, teacher.num_classes), np.float32), np.zeros(0, np.int64))
        rep = finish(teacher, Xr, Pr, np.arange(Xr.shape[0]), lr, r, False, 0)
        # The base strategy runs per class count n - (replay rows actually found for the class).
        have = {int(c): int((lr == c).sum()) for c in teacher.classes}
        base_name = self.fixed_base or req.base
        base = EntropyStrategy() if base_name == "entropy" else RRStrategy()
        need = req.n - min(have.values())
        out = rep
        if need > 0:
            sub = base.run(replace(req, strategy=base_name, n=need,
                                   seed=int(rng.integers(2**63))), teacher)
            keep = np.concatenate([
                np.flatnonzero(sub.labels == c)[: req.n - have[int(c)]] for c in teacher.classes
            ])
            sub = PseudoSet(sub.num_classes, sub.x_khot[keep], sub.x_dense[:0], sub.P[keep],
                            sub.labels[keep])
            out = rep.concat(sub)
        cnt = {int(c): int((out.labels == c).sum()) for c in teacher.classes}
        out.shortfall = {c: req.n - m for c, m in cnt.items() if m < req.n}
        out.queries = teacher.queries - q0
        return out


class MixupRR(MixupStrategy):
    """Mixup on the RR base: R replay + N - R RR samples per class."""

    name = "mixup-rr"
    fixed_base = "rr"


class MixupEntropy(MixupStrategy):
    """Mixup on the Entropy base: R replay + N - R Entropy samples per class."""

    name = "mixup-entropy"
    fixed_base = "entropy"
