"""The `richest` encounter policy: ask the robot in range that knows the most classes.

A living-fleet robot calls its policy whenever robots are in range that it has not asked in
this encounter; the policy names one of them, or None to ask nobody now.
"""

from __future__ import annotations

from agents.peer_policy import Candidate


def richest(me: str, traveller: str, known: frozenset[int],
            candidates: list[Candidate]) -> str | None:
    """The candidate knowing the most classes new to me (then the most classes, the nearest);
    None when nobody in range knows anything new."""
    useful = [c for c in candidates if c.classes - known]
    if not useful:
        return None
    best = min(useful, key=lambda c: (-len(c.classes - known), -len(c.classes),
                                      c.distance, c.peer))
    return best.peer
