"""One CCL stage, split by side: teacher runs programs, student inverts itself and distils.

Paper Sec. III: M_1 = L-bar( I(M_0) U I*(M_0^+) ). I*(teacher) comes over the wire; I(M) is
the student's own reconstruction for classes only it knows (Sec. V-A (5)).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from msgspec.structs import replace

from agents.learning.mlp import MLP, TrainConfig, distill
from protocol.ccl import CpmReply, ProgramRequest, PseudoReply
from protocol.pseudo import (
    QueryBlock,
    decode_cpms,
    decode_queries,
    encode_cpms,
    encode_queries,
    khot_to_dense,
)

from .base import PseudoSet, TeacherState
from .memory import ClassMemory
from .prior import answer_queries, assemble, make_queries
from .registry import PRIOR_FAMILY, REPLAY_FAMILY, get_strategy, run_program
from .wire import WireEncoding, pseudo_from_wire, pseudo_to_wire


@dataclass
class StudentState:
    """The student: its model, the classes it knows, and (oracle strategies only) a buffer of
    retained real samples (its own training set, plus replay samples received from teachers)."""

    model: MLP
    known: np.ndarray
    num_classes: int
    buffer_X: np.ndarray | None = None
    buffer_y: np.ndarray | None = None
    # The first `own_rows` buffer rows are the student's own (first-hand); the rest were
    # received. None: every row given now is its own.
    own_rows: int | None = None
    # A living robot's per-class memory (agents.learning.ccl.memory): when set, a stage
    # distils from it instead of from I(M) U I*(teacher), and the buffer is its real rows.
    memory: ClassMemory | None = None

    def __post_init__(self) -> None:
        self.known = np.unique(np.asarray(self.known, np.int64))
        if (self.buffer_X is None) != (self.buffer_y is None):
            raise ValueError("buffer_X and buffer_y must be given together")
        if self.own_rows is None:
            self.own_rows = 0 if self.buffer_y is None else int(self.buffer_y.size)

    def hops(self) -> dict[int, int]:
        """How the student knows each class it knows (0: first-hand; without a memory every
        class counts as first-hand: the paper's robots keep no provenance)."""
        if self.memory is None:
            return {int(c): 0 for c in self.known}
        return self.memory.hops()


@dataclass
class StageResult:
    student: StudentState
    self_pseudo: PseudoSet  # I(M): what the student rebuilt from itself
    distill_samples: int


def make_request(strategy: str, n: int, student: StudentState, *, seed: int,
                 **params: Any) -> ProgramRequest:
    """Student side: the declarative request for a teacher; Boundary carries the student's
    known classes (its prior support), every other program carries no student information."""
    s = get_strategy(strategy)
    sc = tuple(int(c) for c in student.known) if getattr(s, "uses_student", False) else ()
    return ProgramRequest(strategy=strategy, n=n, seed=seed, student_classes=sc, **params)


# ------------------------------------------------------------------ teacher side


def teacher_serve(teacher: TeacherState, req: ProgramRequest, enc: WireEncoding) -> PseudoReply:
    """Teacher side of a program query: the program's pseudo-set (+ the teacher's classes)."""
    ps = run_program(req, teacher)
    return PseudoReply(classes=[int(c) for c in teacher.classes],
                       pseudo=pseudo_to_wire(ps, enc, teacher.classes),
                       shortfall={int(c): int(m) for c, m in ps.shortfall.items()},
                       queries=int(ps.queries))


def teacher_answer(teacher: TeacherState, queries: QueryBlock, enc: WireEncoding) -> CpmReply:
    """Teacher side of explicit queries (Prior): plain CPMs (+ the teacher's classes)."""
    X = decode_queries(queries)
    if X.dtype.kind == "i":  # k-hot queries
        X = khot_to_dense(X, teacher.num_classes)
    P = answer_queries(teacher, X)
    return CpmReply(classes=[int(c) for c in teacher.classes],
                    cpms=encode_cpms(P, num_classes=teacher.num_classes, p_enc=enc.p,
                                     p_k=enc.p_k))


# ------------------------------------------------------------------ student side


def student_receive(reply: PseudoReply) -> tuple[PseudoSet, np.ndarray]:
    """Decode a `teacher_serve` reply -> (I*(teacher), teacher classes)."""
    if not isinstance(reply, PseudoReply):
        raise ValueError(f"expected a pseudo-sample answer, got {type(reply).__name__}")
    tc = _classes(reply.classes)
    ps = pseudo_from_wire(reply.pseudo, tc)
    ps.shortfall = {int(c): int(m) for c, m in reply.shortfall.items()}
    ps.queries = int(reply.queries)
    return ps, tc


def prior_queries(student: StudentState, n: int, *, seed: int,
                  enc: WireEncoding) -> tuple[np.ndarray, QueryBlock]:
    """Student side of Prior: (X kept locally, the queries to send)."""
    if student.buffer_X is None or student.buffer_y is None:
        raise ValueError("the Prior strategy needs the student's retained samples")
    own = np.isin(student.buffer_y, student.known)
    X, _ = make_queries(student.buffer_X[own], student.buffer_y[own], n, seed=seed)
    block = encode_queries(X, num_classes=student.num_classes, x_enc=enc.x_dense)
    return decode_queries(block), block  # the student uses the values the teacher will see


def prior_receive(X: np.ndarray, reply: CpmReply, num_classes: int
                  ) -> tuple[PseudoSet, np.ndarray]:
    """Student side of Prior: pair its queries with the teacher's CPMs."""
    if not isinstance(reply, CpmReply):
        raise ValueError(f"expected a CPM answer, got {type(reply).__name__}")
    tc = _classes(reply.classes)
    P = decode_cpms(reply.cpms)
    if P.shape[0] != X.shape[0]:
        raise ValueError(f"teacher answered {P.shape[0]} CPMs for {X.shape[0]} queries")
    return assemble(X, P, tc, num_classes), tc


def self_request(strategy_req: ProgramRequest, teacher_classes: np.ndarray,
                 has_buffer: bool, seed: int) -> ProgramRequest:
    """The program the student runs on itself for I(M).

    Same strategy as towards the teacher, with the roles swapped for Boundary (the "other"
    classes are the teacher's); Prior becomes Replay on the student's own samples (the student
    is bundled with them); oracle strategies without a buffer fall back to RR.
    """
    s = strategy_req.strategy
    if s in PRIOR_FAMILY:
        s = "replay"
    if s in REPLAY_FAMILY and not has_buffer:
        s = "rr"
    sc = tuple(int(c) for c in teacher_classes) if s == "boundary" else ()
    return replace(strategy_req, strategy=s, seed=seed, student_classes=sc)


def self_invert(student: StudentState, classes: np.ndarray, strategy_req: ProgramRequest,
                teacher_classes: np.ndarray, *, seed: int) -> PseudoSet:
    """I(M): pseudo-samples of `classes` from the student's own model (n per class).

    Classes a replay-type program cannot cover (no retained samples) are topped up by RR.
    """
    if classes.size == 0:
        return PseudoSet.empty(student.num_classes, strategy_req.k)
    has_buf = student.buffer_X is not None
    me = TeacherState(student.model, classes, student.num_classes,
                      student.buffer_X if has_buf else None,
                      student.buffer_y if has_buf else None)
    req = self_request(strategy_req, teacher_classes, has_buf, seed)
    ps = run_program(req, me)
    if ps.shortfall:
        short = np.array(sorted(ps.shortfall), np.int64)
        fill_n = max(ps.shortfall.values())
        sub_t = TeacherState(student.model, short, student.num_classes)
        sub = run_program(replace(req, strategy="rr", n=fill_n, seed=seed + 1), sub_t)
        keep = np.concatenate([np.flatnonzero(sub.labels == c)[: ps.shortfall[int(c)]]
                               for c in short])
        sub = PseudoSet(sub.num_classes, sub.x_khot[keep], sub.x_dense[:0], sub.P[keep],
                        sub.labels[keep])
        ps = ps.concat(sub)
        ps.shortfall = {}
    return ps


def ccl_stage(
    student: StudentState,
    teacher_pseudo: PseudoSet,
    teacher_classes: np.ndarray,
    *,
    strategy_req: ProgramRequest,
    seed: int,
    config: TrainConfig | None = None,
    teacher_hops: Mapping[int, int] | None = None,
) -> StageResult:
    """Student side: L-bar( I(M) U I*(teacher) ) with soft targets -> the new student.

    I(M) covers the classes known to the student but not to the teacher; classes the teacher
    knows are described by the teacher's pseudo-samples only (Sec. V-A (5)). A student with
    a memory distils from its memory after absorbing the answer instead (`memory_stage`).
    """
    if student.memory is not None:
        return memory_stage(student, teacher_pseudo, teacher_classes, strategy_req=strategy_req,
                            seed=seed, config=config, teacher_hops=teacher_hops or {})
    tc = np.unique(np.asarray(teacher_classes, np.int64))
    only_student = np.setdiff1d(student.known, tc)
    mine = self_invert(student, only_student, strategy_req, tc, seed=seed)
    union = mine.concat(teacher_pseudo)
    if union.n == 0:
        raise ValueError("nothing to distil: empty I(M) and I*(teacher)")
    model = distill(union.X(), union.P, student.num_classes, seed=seed, config=config)
    bx, by = student.buffer_X, student.buffer_y
    if bx is not None and by is not None and strategy_req.strategy in REPLAY_FAMILY:
        # Received replay rows are real samples of the teacher: the student keeps them, each
        # once (in a living fleet most of an answer is rows the student holds already, its
        # own sent back among them: kept again they grew a robot's buffer 26,213 rows for
        # 3,425 distinct ones in 30 min).
        (_, _), (_, dl) = teacher_pseudo.split_rows()
        rx = teacher_pseudo.x_dense.astype(np.float32)
        new_rows = _unseen(bx, rx)
        bx = np.concatenate([bx, rx[new_rows]])
        by = np.concatenate([by, dl[new_rows]])
    new = StudentState(model, np.union1d(student.known, tc), student.num_classes, bx, by,
                       own_rows=student.own_rows)
    return StageResult(new, mine, union.n)


def memory_stage(
    student: StudentState,
    teacher_pseudo: PseudoSet,
    teacher_classes: np.ndarray,
    *,
    strategy_req: ProgramRequest,
    seed: int,
    config: TrainConfig | None,
    teacher_hops: Mapping[int, int],
) -> StageResult:
    """A memory student's stage: absorb the answer into the memory and, if it changed,
    distil a new model from the memory alone (agents.learning.ccl.memory); an answer that
    brings nothing new leaves the student as it was."""
    assert student.memory is not None
    tc = np.unique(np.asarray(teacher_classes, np.int64))
    real = strategy_req.strategy == "replay"  # Mixup's rows are mixes, not samples
    mem = student.memory.absorb(teacher_pseudo, tc, teacher_hops, real=real)
    mine = PseudoSet.empty(student.num_classes, strategy_req.k)
    if mem is None:
        return StageResult(student, mine, 0)
    X, P = mem.training_set()
    if not mem.rule.anchor:  # the ablation: own classes rebuilt from the model, as I(M) is
        own = np.asarray(sorted(mem.own), np.int64)
        mine = self_invert(student, own, strategy_req, tc, seed=seed)
        X, P = np.concatenate([X, mine.X()]), np.concatenate([P, mine.P])
    model = distill(X, P, student.num_classes, seed=seed, config=config)
    known = np.asarray(list(mem.hops()), np.int64)  # the classes it holds samples of
    new = StudentState(model, known, student.num_classes, memory=mem,
                       **_buffer_of(mem, student.buffer_X is not None))
    return StageResult(new, mine, int(X.shape[0]))


def _buffer_of(mem: ClassMemory, keeps_buffer: bool) -> dict[str, Any]:
    """An oracle student's buffer when it has a memory: the real rows the memory holds."""
    if not keeps_buffer:
        return {}
    X, y, own = mem.real_rows()
    return {"buffer_X": X, "buffer_y": y, "own_rows": own}


def ccl_stage_model(
    student_model: MLP,
    student_known_classes: np.ndarray,
    teacher_pseudo: PseudoSet,
    teacher_classes: np.ndarray,
    *,
    strategy_req: ProgramRequest,
    seed: int,
    buffer_X: np.ndarray | None = None,
    buffer_y: np.ndarray | None = None,
    config: TrainConfig | None = None,
) -> tuple[MLP, np.ndarray]:
    """`ccl_stage` for callers that keep model and known classes apart -> (new model, known)."""
    st = StudentState(student_model, student_known_classes, student_model.num_classes,
                      buffer_X, buffer_y)
    res = ccl_stage(st, teacher_pseudo, teacher_classes, strategy_req=strategy_req, seed=seed,
                    config=config)
    return res.student.model, res.student.known


def _classes(classes: list[int]) -> np.ndarray:
    tc = np.asarray(classes)
    if tc.ndim != 1 or tc.size == 0 or not np.issubdtype(tc.dtype, np.integer):
        raise ValueError("teacher 'classes' must be a non-empty list of ints")
    if np.unique(tc).size != tc.size:
        raise ValueError("teacher 'classes' must be distinct")
    return tc.astype(np.int64)


def _unseen(held: np.ndarray, received: np.ndarray) -> np.ndarray:
    """Indices of the received rows not in `held` and not repeated among themselves; rows are
    compared as float16 (the wire's precision for dense rows, so a row sent back matches)."""
    seen = {r.tobytes() for r in np.asarray(held, np.float16)}
    keep = []
    for i, r in enumerate(np.asarray(received, np.float16)):
        b = r.tobytes()
        if b not in seen:
            seen.add(b)
            keep.append(i)
    return np.asarray(keep, np.int64)
