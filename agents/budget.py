"""Budget fitting of a budget-aware student: the largest request whose answer fits the window."""

from __future__ import annotations

from bus_sim.link import LinkSession
from protocol import messages as m
from protocol import pseudo

# Bytes of a program answer / query besides the pseudo-sample rows (envelope, headers,
# class list and counts): measured on this protocol, rounded up.
ANSWER_OVERHEAD = 400
REQUEST_BYTES = 300


def fit_budget(link: LinkSession, strategy: str, n: int, p_enc: str, teacher_classes: int,
               own_classes: int, C: int, e: m.Encounter, k: int) -> tuple[int, str]:
    """The largest N (<= the asked N) and the first encoding (the asked one, then top-k) whose
    answer fits in what is left of the window, with one attempt's latency each way."""
    left = (link.window_s - link.t - 2 * link.spec.latency_s) * link.bandwidth_bps / 8
    left = 0.9 * left - ANSWER_OVERHEAD - REQUEST_BYTES  # a margin for the unforeseen
    for enc in dict.fromkeys((p_enc, "topk")):
        p_row = pseudo.p_row_bytes(enc, C, e.p_k)
        # Dense rows for US and Replay, and for Prior (our own rows go out, CPMs come back).
        if strategy in ("us", "replay") or strategy.startswith("prior"):
            row = pseudo.x_row_bytes(e.x_dense, C, k) + p_row
        else:
            row = pseudo.khot_row_bytes(k, C) + p_row
        classes = own_classes if strategy.startswith("prior") else teacher_classes
        fit = int(left // max(1, row * classes))
        if fit >= 1:
            return min(n, fit), enc
    return 1, "topk"  # nothing fits: ask for the least and let the window decide
