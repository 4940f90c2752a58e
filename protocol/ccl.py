"""CCL message bodies: declarative query programs and the pseudo-samples that answer them."""

from __future__ import annotations

import msgspec

from protocol import pseudo
from protocol.messages import Body, register

PROGRAM_QUERY = "program.query"
PSEUDO_REPLY = "program.pseudo"


class ProgramQuery(Body):
    """Run registered program `request["strategy"]` (never code) and answer with pseudo-samples.

    `request` holds the fields of agents.learning.ccl.base.ProgramRequest (strategy, n, k,
    oversample, seed, r, base, max_rounds, student_classes, mix); the teacher validates them.
    """

    request: dict[str, str | int | float | list[int]]
    dense_enc: str = "f32"  # dense x rows (US, Replay); k-hot rows are always packed "khot"
    p_enc: str = "f32"
    p_k: int = 10

    def __post_init__(self) -> None:
        if len(self.request) > 32:
            raise ValueError("program request has too many fields")
        if self.dense_enc not in ("f16", "f32"):
            raise ValueError(f"dense_enc must be f16 or f32, got {self.dense_enc!r}")
        if self.p_enc not in pseudo.P_ENCODINGS:
            raise ValueError(f"p_enc must be one of {pseudo.P_ENCODINGS}")
        if not 1 <= self.p_k <= pseudo.MAX_CLASSES:
            raise ValueError("p_k out of range")


class PseudoBlock(Body):
    """One block of pseudo-samples in the layout of protocol.pseudo.encode_pseudo."""

    n: int
    C: int
    k: int
    x_enc: str
    p_enc: str
    p_k: int
    x: bytes
    p: bytes

    def __post_init__(self) -> None:
        if self.x_enc not in pseudo.X_ENCODINGS or self.p_enc not in pseudo.P_ENCODINGS:
            raise ValueError("unknown pseudo-sample encoding")
        k = self.k if self.x_enc == "khot" else 10
        if not (0 <= self.n <= pseudo.MAX_SAMPLES and 1 <= self.C <= pseudo.MAX_CLASSES
                and 1 <= k <= self.C and 1 <= self.p_k <= self.C):
            raise ValueError("pseudo-sample block dimensions out of range")
        want = pseudo.predicted_bytes(self.n, self.C, self.x_enc, self.p_enc, k=k,
                                      p_k=self.p_k)
        if len(self.x) + len(self.p) != want:
            raise ValueError(f"pseudo-sample block has {len(self.x) + len(self.p)} bytes, "
                             f"its header says {want}")

    def as_dict(self) -> dict[str, object]:
        return {f: getattr(self, f) for f in self.__struct_fields__}


class PseudoReply(Body):
    """Pseudo-samples for the teacher's classes: k-hot rows and/or dense rows."""

    khot: PseudoBlock | None
    dense: PseudoBlock | None
    shortfall: dict[int, int] = msgspec.field(default_factory=dict)
    queries: int = 0


register(PROGRAM_QUERY, ProgramQuery)
register(PSEUDO_REPLY, PseudoReply)
