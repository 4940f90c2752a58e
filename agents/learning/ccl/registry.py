"""The query strategies (built-in and installed plugins) and the teacher-side entry point
`run_program`, which contains a plugin's failure: raised, wrong shape or too many rows."""

from __future__ import annotations

import numpy as np

from agents.plugins import Plugin, Registry, adopter

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState
from .boundary import BoundaryStrategy, ClassConditionalRR
from .entropy import EntropyStrategy
from .mixup import MixupEntropy, MixupRR, MixupStrategy
from .prior import PriorAdditionalEntropy, PriorAdditionalRR, PriorStrategy
from .replay import ReplayStrategy
from .rr import RRStrategy
from .us import UniformStrategy

# The built-in strategies by name (the plugins' registry below starts from them).
REGISTRY: dict[str, Strategy] = {
    s.name: s
    for s in (UniformStrategy(), RRStrategy(), EntropyStrategy(), ReplayStrategy(),
              PriorStrategy(), MixupStrategy(), BoundaryStrategy(), ClassConditionalRR(),
              MixupRR(), MixupEntropy(), PriorAdditionalRR(), PriorAdditionalEntropy())
}
# Families: the strategies that send the student's own samples, and those that read the
# teacher's retained samples (their named variants included).
PRIOR_FAMILY = ("prior", "prior-rr", "prior-entropy")
MIXUP_FAMILY = ("mixup", "mixup-rr", "mixup-entropy")
REPLAY_FAMILY = ("replay",) + MIXUP_FAMILY  # the student keeps received replay rows
PAPER_STRATEGIES = ("us", "rr", "entropy", "replay", "prior", "mixup")  # Sec. IV-B; the rest ours


class ProgramFailed(ValueError):
    """A strategy's program failed on the teacher (raised, or answered an unusable pseudo-set);
    the message names the strategy and the package that ships it. The teacher's fault, not
    the request's: the teacher endpoint answers it as `program_failed`."""


def _black_box(s: Strategy) -> None:
    if s.student_side or s.oracle:
        raise ValueError("a plugin strategy is a black-box program the teacher runs "
                         "(student_side and oracle are the built-ins')")


STRATEGIES: Registry[Strategy] = Registry(
    "strategy", adopter("strategy", Strategy, rules=_black_box), REGISTRY.items())


def get_strategy(name: str) -> Strategy:
    """The strategy `name`, built-in or installed (UnknownPlugin, a ValueError, otherwise)."""
    return STRATEGIES.get(name)


def run_program(req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
    """Teacher side: run the program named by `req.strategy` on the black box.

    UnknownPlugin if this teacher has no such strategy; ProgramFailed if a plugin's program
    raised, or any program answered something that is not at most n pseudo-samples per
    teacher class."""
    if not isinstance(req, ProgramRequest):
        raise TypeError(f"req must be a ProgramRequest, got {type(req).__name__}")
    p = STRATEGIES.info(req.strategy)
    s = p.obj
    if s.oracle and not s.student_side and teacher.replay_X is None:
        raise ValueError(f"strategy {req.strategy!r} is an oracle and needs a replay buffer")
    try:
        ps = s.run(req, teacher)
    except Exception as e:
        if p.builtin:  # ours: a TypeError/ValueError says the request is unusable
            raise
        raise ProgramFailed(f"strategy {p.label()} raised {type(e).__name__}: {e}") from None
    check_answer(ps, req, teacher, p)
    return ps


def check_answer(ps: object, req: ProgramRequest, teacher: TeacherState,
                 p: Plugin[Strategy]) -> None:
    """ProgramFailed unless `ps` is a pseudo-set over the teacher's classes with at most n
    rows per class and finite probabilities (what a student may receive of a program)."""
    def fail(why: str) -> None:
        raise ProgramFailed(f"strategy {p.label()} answered {why}")

    if not isinstance(ps, PseudoSet):
        fail(f"a {type(ps).__name__}, not a PseudoSet")
    assert isinstance(ps, PseudoSet)
    if ps.num_classes != teacher.num_classes:
        fail(f"{ps.num_classes} classes, the teacher has {teacher.num_classes}")
    k = int(teacher.classes.size)
    if ps.n > req.n * k:
        fail(f"{ps.n} rows; at most n x classes = {req.n} x {k} = {req.n * k}")
    labels = np.asarray(ps.labels)
    if labels.size and not np.isin(labels, teacher.classes).all():
        fail("labels outside the teacher's classes")
    if labels.size and np.bincount(labels.astype(np.int64)).max() > req.n:
        fail(f"more than n = {req.n} rows for one class")
    P = np.asarray(ps.P)
    if P.dtype.kind != "f" or not np.isfinite(P).all() or (P.size and (P.min() < 0 or P.max() > 1)):
        fail("probabilities that are not finite numbers in [0, 1]")
    if ps.x_khot.shape[0] and (ps.x_khot.dtype.kind not in "iu" or ps.x_khot.min() < 0
                               or ps.x_khot.max() >= teacher.num_classes):
        fail("k-hot rows that are not class indices")
    if ps.x_dense.shape[0] and not np.isfinite(ps.x_dense).all():
        fail("dense rows that are not finite")
