"""Privacy audit of a recording, from the recording alone: what crossed the bus.

Checks every message of a fleet.mcap:
- it decodes under the strict schema of a registered kind (no unknown kinds, no extra
  fields), so nothing but the protocol's declared fields ever crossed — in particular no
  model weights: no kind carries them;
- dense x rows (real-valued inputs) travel only in answers to the programs that produce
  them: US (synthetic uniform queries) and the declared oracles Replay and Mixup;
- explicit queries (`cpm.query`, the student's own samples) travel only in encounters whose
  strategy is the declared oracle Prior.
It keeps the dense rows of non-oracle answers (`Audit.dense_by_teacher`): the check that
none equals a robot's private data must rebuild the world, so it lives above the rooms it
needs (fleet.privacy_audit).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import pseudo
from protocol.ccl import CPM_QUERY, PROGRAM_QUERY, PSEUDO_REPLY
from protocol.envelope import ProtocolError, decode
from protocol.messages import ENCOUNTER, REGISTRY
from recordings.replay import Recording, load

ORACLES = {"replay", "mixup", "prior"}
DENSE_PROGRAMS = {"us", "replay", "mixup"}


@dataclass
class Audit:
    messages: int = 0
    kinds: Counter = field(default_factory=Counter)
    dense_rows: Counter = field(default_factory=Counter)  # strategy -> dense x rows received
    query_rows: int = 0  # explicit (Prior) query rows sent
    violations: list[str] = field(default_factory=list)
    # (teacher, strategy) -> dense x rows of its non-oracle answers, to compare with its data
    dense_by_teacher: dict[tuple[str, str], list[np.ndarray]] = field(default_factory=dict)


def _rows(block: pseudo.PseudoBlock) -> np.ndarray:
    x, _ = pseudo.decode_pseudo(block)
    return np.asarray(x, np.float32)


def audit_recording(rec: Recording) -> Audit:
    """The checks that need nothing but the recording."""
    out = Audit()
    strategy_of: dict[tuple[str, str], str] = {}  # (student, teacher) -> last program
    encounter_of: dict[str, str] = {}  # student -> strategy of its current encounter
    for m in rec.messages:
        out.messages += 1
        try:
            env, body = decode(m.data, max_bytes=len(m.data))
        except ProtocolError as e:
            out.violations.append(f"{m.topic}: undecodable message ({e.code})")
            continue
        out.kinds[env.kind] += 1
        if env.kind not in REGISTRY:
            out.violations.append(f"{m.topic}: unregistered kind {env.kind}")
        if env.kind == ENCOUNTER:
            encounter_of[env.dst] = body.strategy
        elif env.kind == PROGRAM_QUERY:
            strategy_of[(env.src, env.dst)] = body.request.strategy
        elif env.kind == CPM_QUERY:
            out.query_rows += body.queries.n
            if encounter_of.get(env.src) != "prior":
                out.violations.append(f"{m.topic}: explicit queries outside a Prior encounter")
        elif env.kind == PSEUDO_REPLY:
            strategy = strategy_of.get((env.dst, env.src), "?")
            n_dense = body.pseudo.dense.n
            if n_dense:
                out.dense_rows[strategy] += n_dense
                if strategy not in DENSE_PROGRAMS:
                    out.violations.append(f"{m.topic}: {n_dense} dense rows in a {strategy} "
                                          "answer")
                if strategy not in ORACLES:
                    out.dense_by_teacher.setdefault((env.src, strategy), []).append(
                        _rows(body.pseudo.dense))
    return out


def audit(path: str | Path) -> Audit:
    """Audit a fleet.mcap from the recording alone."""
    return audit_recording(load(path))
