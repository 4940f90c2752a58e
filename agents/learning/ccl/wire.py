"""PseudoSet <-> wire dicts (protocol.pseudo layouts): a k-hot part and a dense part."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.pseudo import (
    P_ENCODINGS,
    decode_pseudo,
    encode_pseudo,
    predicted_bytes,
)

from .base import PseudoSet, restricted_argmax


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


def pseudo_to_wire(ps: PseudoSet, enc: WireEncoding) -> dict[str, Any]:
    """-> {"C": int, "khot": encode_pseudo dict, "dense": encode_pseudo dict} (msgpack-able)."""
    (pk, _), (pd, _) = ps.split_rows()
    C = ps.num_classes
    return {
        "C": C,
        "khot": encode_pseudo(ps.x_khot, pk, num_classes=C, x_enc="khot", p_enc=enc.p,
                              p_k=enc.p_k),
        "dense": encode_pseudo(ps.x_dense, pd, num_classes=C, x_enc=enc.x_dense, p_enc=enc.p,
                               p_k=enc.p_k),
    }


def pseudo_from_wire(msg: dict[str, Any], teacher_classes: np.ndarray) -> PseudoSet:
    """Validate and decode; labels are recomputed as the teacher's argmax over its classes."""
    if not isinstance(msg, dict) or set(msg) != {"C", "khot", "dense"}:
        raise ValueError("pseudo-set message must be a dict with keys C, khot, dense")
    xk, Pk = decode_pseudo(msg["khot"])
    xd, Pd = decode_pseudo(msg["dense"])
    C = msg["C"]
    if msg["khot"]["C"] != C or msg["dense"]["C"] != C:
        raise ValueError("pseudo-set parts disagree on the number of classes")
    if msg["khot"]["x_enc"] != "khot" or msg["dense"]["x_enc"] == "khot":
        raise ValueError("pseudo-set parts have the wrong x encodings")
    tc = np.unique(np.asarray(teacher_classes, np.int64))
    if tc.size == 0 or tc.min() < 0 or tc.max() >= C:
        raise ValueError(f"teacher classes must be non-empty and lie in [0, {C})")
    P = np.concatenate([Pk, Pd])
    labels = restricted_argmax(P, tc) if P.shape[0] else np.zeros(0, np.int64)
    if xk.shape[0] == 0:
        xk = np.zeros((0, 10), np.int64)
    return PseudoSet(C, xk, xd, P, labels.astype(np.int64))


def wire_bytes(msg: dict[str, Any]) -> int:
    """Payload bytes of a pseudo-set message (x and p blocks; headers not counted)."""
    return sum(len(msg[part]["x"]) + len(msg[part]["p"]) for part in ("khot", "dense"))


def predicted_set_bytes(n_khot: int, n_dense: int, num_classes: int, k: int,
                        enc: WireEncoding) -> int:
    """Exact `wire_bytes` of a set with n_khot k-hot rows and n_dense dense rows."""
    return (predicted_bytes(n_khot, num_classes, "khot", enc.p, k, enc.p_k)
            + predicted_bytes(n_dense, num_classes, enc.x_dense, enc.p, 1, enc.p_k))
