"""The fixed registry of query programs and the teacher-side entry point `run_program`."""

from __future__ import annotations

from .base import ProgramRequest, PseudoSet, Strategy, TeacherState
from .boundary import BoundaryStrategy, ClassConditionalRR
from .entropy import EntropyStrategy
from .mixup import MixupEntropy, MixupRR, MixupStrategy
from .prior import PriorAdditionalEntropy, PriorAdditionalRR, PriorStrategy
from .replay import ReplayStrategy
from .rr import RRStrategy
from .us import UniformStrategy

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


def get_strategy(name: str) -> Strategy:
    if name not in REGISTRY:
        raise ValueError(f"unknown strategy {name!r}; registered: {sorted(REGISTRY)}")
    return REGISTRY[name]


def run_program(req: ProgramRequest, teacher: TeacherState) -> PseudoSet:
    """Teacher side: run the registered program named by `req.strategy` on the black box."""
    if not isinstance(req, ProgramRequest):
        raise TypeError(f"req must be a ProgramRequest, got {type(req).__name__}")
    s = get_strategy(req.strategy)
    if s.oracle and not s.student_side and teacher.replay_X is None:
        raise ValueError(f"strategy {req.strategy!r} is an oracle and needs a replay buffer")
    return s.run(req, teacher)
