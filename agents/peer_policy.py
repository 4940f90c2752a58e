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

Each policy is a function `(me, traveller, known, candidates) -> str | None`; installed
plugins add others (agents.plugins, group `ccl_fleet.policies`, docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agents.plugins import Registry, adopter


@dataclass(frozen=True)
class Candidate:
    """A robot in range that has not been asked in this encounter."""

    peer: str
    distance: float
    classes: frozenset[int]


# me, the traveller's id (the `traveller` policy's), the classes I know, whom I may ask.
Policy = Callable[[str, str, frozenset[int], list[Candidate]], "str | None"]


def traveller(me: str, traveller: str, known: frozenset[int],
              candidates: list[Candidate]) -> str | None:
    if me != traveller:
        return None
    return min(candidates, key=lambda c: (c.distance, c.peer)).peer


def gossip(me: str, traveller: str, known: frozenset[int],
           candidates: list[Candidate]) -> str | None:
    return min(candidates, key=lambda c: (c.distance, c.peer)).peer


def novelty(me: str, traveller: str, known: frozenset[int],
            candidates: list[Candidate]) -> str | None:
    useful = [c for c in candidates if c.classes - known]
    if not useful:
        return None
    return min(useful, key=lambda c: (-len(c.classes - known) / len(c.classes),
                                      c.distance, c.peer)).peer


POLICIES: Registry[Policy] = Registry("policy", adopter(
    "encounter policy", what="a function (me, traveller, known, candidates) -> peer or None"), [
    ("traveller", traveller), ("gossip", gossip), ("novelty", novelty)])


class PolicyFailed(ValueError):
    """A policy raised or chose a robot that is not a candidate; the message names it."""


def choose(policy: str, me: str, traveller: str, known: frozenset[int],
           candidates: list[Candidate]) -> str | None:
    """The robot to ask now, or None (UnknownPlugin: no such policy; PolicyFailed)."""
    if not candidates:
        return None
    p = POLICIES.info(policy)
    try:
        peer = p.obj(me, traveller, known, list(candidates))
    except Exception as e:
        if p.builtin:
            raise
        raise PolicyFailed(f"policy {p.label()} raised {type(e).__name__}: {e}") from None
    if peer is not None and peer not in {c.peer for c in candidates}:
        raise PolicyFailed(f"policy {p.label()} chose {peer!r}, not one of the robots in "
                           "range it may ask")
    return peer
