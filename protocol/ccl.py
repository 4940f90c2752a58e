"""CCL message bodies: declarative query programs, explicit queries, and pseudo-sample answers.

The nested blocks are the layouts of `protocol.pseudo` (PseudoBlock, QueryBlock, CpmBlock);
their byte strings are validated in full by the matching decoders.
"""

from __future__ import annotations

from protocol import pseudo
from protocol.messages import MAX_CLASSES, Body, Count, register
from protocol.pseudo import CpmBlock, PseudoBlock, QueryBlock

PROGRAM_QUERY = "program.query"
PSEUDO_REPLY = "program.pseudo"
CPM_QUERY = "cpm.query"
CPM_REPLY = "cpm.reply"

MAX_N = 10_000  # pseudo-samples per class a request may ask for
MAX_OVERSAMPLE = 1000
MAX_ROUNDS = 64
MAX_STRATEGY_LEN = 32

__all__ = ["CpmBlock", "PseudoBlock", "QueryBlock"]  # re-exported: the blocks of the bodies


def check_encodings(x_dense: str, p_enc: str, p_k: int) -> None:
    """The wire encodings a CCL answer may use (protocol.pseudo)."""
    if x_dense not in ("f16", "f32"):
        raise ValueError(f"x_dense must be f16 or f32, got {x_dense!r}")
    if p_enc not in pseudo.P_ENCODINGS:
        raise ValueError(f"p_enc must be one of {pseudo.P_ENCODINGS}, got {p_enc!r}")
    if not 1 <= p_k <= MAX_CLASSES:
        raise ValueError(f"p_k must be in 1..{MAX_CLASSES}, got {p_k}")


def _int_in(name: str, v: object, lo: int, hi: int) -> None:
    if type(v) is not int or not lo <= v <= hi:  # type(): a bool is not a count
        raise ValueError(f"program request field {name!r} must be an int in [{lo}, {hi}], "
                         f"got {v!r}")


class ProgramRequest(Body):
    """A declarative query program: a registry name plus parameters (never code on the wire).

    strategy    the registered program (`us`, `rr`, `entropy`, `replay`, `mixup`, ours
                `boundary`, `ccrr`)
    n           pseudo-samples per place class (paper Sec. V-A (4))
    k           ranks kept in a k-hot RR query (paper: k = 10)
    oversample  Entropy / Boundary: candidates generated per kept sample
    seed        seeds every random choice of the program
    r           Mixup: replay samples per class (paper: R = 1)
    base        Mixup: strategy of the other N - R samples ("rr" or "entropy")
    max_rounds  generation rounds before the per-class top-up (see docs/ccl.md)
    student_classes  Boundary (ours): the student's known classes, its prior support
    mix         Boundary (ours): probability that a rank 2..k slot is a student class

    Omitted fields take their defaults; every field is checked on construction and on decode
    (an out-of-range value is an `invalid_body`). `student_classes` is kept sorted.
    """

    strategy: str
    n: int
    k: int = 10
    oversample: int = 4
    seed: int = 0
    r: int = 1
    base: str = "rr"
    max_rounds: int = 8
    student_classes: tuple[int, ...] = ()
    mix: float = 0.5

    def __post_init__(self) -> None:
        if (not isinstance(self.strategy, str)
                or not 1 <= len(self.strategy) <= MAX_STRATEGY_LEN):
            raise ValueError("program request field 'strategy' must be a name of 1.."
                             f"{MAX_STRATEGY_LEN} characters, got {self.strategy!r}")
        for name, lo, hi in (("n", 1, MAX_N), ("k", 1, MAX_CLASSES),
                             ("oversample", 1, MAX_OVERSAMPLE), ("r", 0, MAX_N),
                             ("max_rounds", 1, MAX_ROUNDS), ("seed", 0, 2**63 - 1)):
            _int_in(name, getattr(self, name), lo, hi)
        if self.base not in ("rr", "entropy"):
            raise ValueError(f"program request field 'base' must be 'rr' or 'entropy', "
                             f"got {self.base!r}")
        if (isinstance(self.mix, bool) or not isinstance(self.mix, int | float)
                or not 0.0 <= self.mix <= 1.0):
            raise ValueError(f"program request field 'mix' must be a number in [0, 1], "
                             f"got {self.mix!r}")
        sc = tuple(int(c) for c in self.student_classes)
        if (len(sc) > MAX_CLASSES or any(not 0 <= c < MAX_CLASSES for c in sc)
                or len(set(sc)) != len(sc)):
            raise ValueError("program request field 'student_classes' must be distinct class "
                             f"ids in [0, {MAX_CLASSES})")
        self.student_classes = tuple(sorted(sc))


class ProgramQuery(Body):
    """Run registered program `request.strategy` (never code) and answer with pseudo-samples."""

    request: ProgramRequest
    x_dense: str  # encoding of dense x rows (US, Replay): f16 or f32; k-hot rows are packed
    p_enc: str  # f16, f32 or topk
    p_k: int  # kept probabilities when p_enc = topk (sent, and checked, whatever p_enc)

    def __post_init__(self) -> None:
        check_encodings(self.x_dense, self.p_enc, self.p_k)


class PseudoWire(Body):
    """A pseudo-set: k-hot rows and dense rows, grouped by class with per-class counts."""

    C: int
    khot: PseudoBlock
    dense: PseudoBlock
    khot_counts: list[Count]
    dense_counts: list[Count]


class PseudoReply(Body):
    """The teacher's classes and the pseudo-samples the program produced for them."""

    classes: list[int]
    pseudo: PseudoWire
    shortfall: dict[int, Count]  # class -> samples the program could not produce
    queries: Count  # black-box evaluations spent


class CpmQuery(Body):
    """Explicit queries (the Prior strategy), answered with plain CPMs."""

    queries: QueryBlock
    p_enc: str
    p_k: int

    def __post_init__(self) -> None:
        check_encodings("f16", self.p_enc, self.p_k)


class CpmReply(Body):
    classes: list[int]
    cpms: CpmBlock


register(PROGRAM_QUERY, ProgramQuery)
register(PSEUDO_REPLY, PseudoReply)
register(CPM_QUERY, CpmQuery)
register(CPM_REPLY, CpmReply)
