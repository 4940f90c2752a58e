"""Whom a living-fleet robot asks among the robots in range: the encounter policies.

Every robot always answers (it is a teacher to whoever asks); a policy only decides whom it
asks, one exchange at a time and at most once per encounter:

- `traveller` (the paper's): one designated robot learns from everyone it meets, nearest
  first; the others only answer.
- `gossip`: every robot asks everyone it meets, nearest first — both robots of an encounter
  learn from each other.
- `novelty` (ours): ask only a robot that knows classes I do not, cheapest first: an answer
  costs about N rows per class the teacher knows, and brings the classes new to me, so the
  robot with the most new classes per class it knows goes first (then the nearest).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Candidate:
    """A robot in range that has not been asked in this encounter."""

    peer: str
    distance: float
    classes: frozenset[int]


def choose(policy: str, me: str, traveller: str, known: frozenset[int],
           candidates: list[Candidate]) -> str | None:
    """The robot to ask now, or None."""
    if not candidates:
        return None
    if policy == "traveller":
        if me != traveller:
            return None
        return min(candidates, key=lambda c: (c.distance, c.peer)).peer
    if policy == "gossip":
        return min(candidates, key=lambda c: (c.distance, c.peer)).peer
    if policy == "novelty":
        useful = [c for c in candidates if c.classes - known]
        if not useful:
            return None
        return min(useful, key=lambda c: (-len(c.classes - known) / len(c.classes),
                                          c.distance, c.peer)).peer
    raise ValueError(f"unknown encounter policy {policy!r}")
