"""PseudoSet <-> the protocol's PseudoWire (protocol.pseudo layouts): k-hot and dense parts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.ccl import PseudoWire
from protocol.pseudo import (
    P_ENCODINGS,
    decode_pseudo,
    encode_pseudo,
    predicted_bytes,
)

from .base import PseudoSet


@dataclass(frozen=True)
class WireEncoding:
    """How a PseudoSet travels: dense x as f16/f32, P as f32/f16/topk (p_k entries).

    k-hot x (RR, Entropy, Boundary) always travels as packed indices ("khot").
    """

    x_dense: str = "f16"
    p: str = "f16"
    p_k: int = 10

    def __post_init__(self) -> None:
        if self.x_dense not in ("f16", "f32"):
            raise ValueError(f"x_dense must be 'f16' or 'f32', got {self.x_dense!r}")
        if self.p not in P_ENCODINGS:
            raise ValueError(f"p must be one of {P_ENCODINGS}, got {self.p!r}")


def pseudo_to_wire(ps: PseudoSet, enc: WireEncoding, classes: np.ndarray) -> PseudoWire:
    """The set as the protocol's PseudoWire block.

    Rows of each part are sent grouped by label in the order of `classes`; the counts (one int
    per class, a few bytes) let the receiver restore every label exactly.
    """
    cl = np.asarray(classes, np.int64)
    (pk, lk), (pd, ld) = ps.split_rows()
    if not (np.all(np.isin(lk, cl)) and np.all(np.isin(ld, cl))):
        raise ValueError("pseudo-set labels must lie in the announced classes")
    rank = {int(c): i for i, c in enumerate(cl)}
    ok = np.argsort(np.array([rank[int(c)] for c in lk], np.int64), kind="stable")
    od = np.argsort(np.array([rank[int(c)] for c in ld], np.int64), kind="stable")
    C = ps.num_classes
    return PseudoWire(
        C=C,
        khot=encode_pseudo(ps.x_khot[ok], pk[ok], num_classes=C, x_enc="khot", p_enc=enc.p,
                           p_k=enc.p_k),
        dense=encode_pseudo(ps.x_dense[od], pd[od], num_classes=C, x_enc=enc.x_dense,
                            p_enc=enc.p, p_k=enc.p_k),
        khot_counts=[int((lk == c).sum()) for c in cl],
        dense_counts=[int((ld == c).sum()) for c in cl],
    )


def pseudo_from_wire(msg: PseudoWire, teacher_classes: np.ndarray) -> PseudoSet:
    """Validate and decode; labels are restored from the per-class counts."""
    if not isinstance(msg, PseudoWire):
        raise ValueError(f"expected a PseudoWire, got {type(msg).__name__}")
    xk, Pk = decode_pseudo(msg.khot)
    xd, Pd = decode_pseudo(msg.dense)
    C = msg.C
    if msg.khot.C != C or msg.dense.C != C:
        raise ValueError("pseudo-set parts disagree on the number of classes")
    if msg.khot.x_enc != "khot" or msg.dense.x_enc == "khot":
        raise ValueError("pseudo-set parts have the wrong x encodings")
    tc = np.asarray(teacher_classes, np.int64)
    if (tc.ndim != 1 or tc.size == 0 or tc.min() < 0 or tc.max() >= C
            or np.unique(tc).size != tc.size):
        raise ValueError(f"teacher classes must be distinct and lie in [0, {C})")
    labels = []
    for part, n in (("khot_counts", xk.shape[0]), ("dense_counts", xd.shape[0])):
        cnt = getattr(msg, part)
        if (not isinstance(cnt, list) or len(cnt) != tc.size
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in cnt)
                or sum(cnt) != n):
            raise ValueError(f"{part} must be {tc.size} non-negative ints summing to {n}")
        labels.append(np.repeat(tc, cnt))
    if xk.shape[0] == 0:
        xk = np.zeros((0, 10), np.int64)
    return PseudoSet(C, xk, xd, np.concatenate([Pk, Pd]), np.concatenate(labels).astype(np.int64))


def wire_bytes(msg: PseudoWire) -> int:
    """Payload bytes of a pseudo-set (x and p blocks; headers not counted)."""
    return sum(len(part.x) + len(part.p) for part in (msg.khot, msg.dense))


def predicted_set_bytes(n_khot: int, n_dense: int, num_classes: int, k: int,
                        enc: WireEncoding) -> int:
    """Exact `wire_bytes` of a set with n_khot k-hot rows and n_dense dense rows."""
    return (predicted_bytes(n_khot, num_classes, "khot", enc.p, k, enc.p_k)
            + predicted_bytes(n_dense, num_classes, enc.x_dense, enc.p, 1, enc.p_k))
