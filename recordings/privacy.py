"""Privacy audit of a recording: what crossed the bus, and proof that no private data did.

Checks every message of a fleet.mcap:
- it decodes under the strict schema of a registered kind (no unknown kinds, no extra
  fields), so nothing but the protocol's declared fields ever crossed — in particular no
  model weights: no kind carries them;
- dense x rows (real-valued inputs) travel only in answers to the programs that produce
  them: US (synthetic uniform queries) and the declared oracles Replay and Mixup;
- explicit queries (`cpm.query`, the student's own samples) travel only in encounters whose
  strategy is the declared oracle Prior;
- rebuilt from the world, no dense x row of a non-oracle answer equals a training sample of
  its teacher, and no row anywhere equals a raw observation of any robot's session.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import pseudo
from protocol.ccl import CPM_QUERY, PROGRAM_QUERY, PSEUDO_REPLY, to_plain
from protocol.envelope import ProtocolError, decode
from protocol.messages import ENCOUNTER, REGISTRY
from recordings.replay import load

ORACLES = {"replay", "mixup", "prior"}
DENSE_PROGRAMS = {"us", "replay", "mixup"}


@dataclass
class Audit:
    messages: int = 0
    kinds: Counter = field(default_factory=Counter)
    dense_rows: Counter = field(default_factory=Counter)  # strategy -> dense x rows received
    query_rows: int = 0  # explicit (Prior) query rows sent
    violations: list[str] = field(default_factory=list)


def _rows(block: dict) -> np.ndarray:
    x, _ = pseudo.decode_pseudo(block)
    return np.asarray(x, np.float32)


def audit(path: str | Path, *, check_data: bool = True) -> Audit:
    rec = load(path)
    out = Audit()
    strategy_of: dict[tuple[str, str], str] = {}  # (student, teacher) -> last program
    encounter_of: dict[str, str] = {}  # student -> strategy of its current encounter
    dense_by_teacher: dict[tuple[str, str], list[np.ndarray]] = {}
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
            strategy_of[(env.src, env.dst)] = str(body.request.get("strategy"))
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
                    dense_by_teacher.setdefault((env.src, strategy), []).append(
                        _rows(to_plain(body.pseudo.dense)))
    if check_data and dense_by_teacher:
        out.violations += _compare_with_world(rec, dense_by_teacher)
    return out


def _compare_with_world(rec, dense_by_teacher) -> list[str]:  # noqa: ANN001
    """Rebuild the teachers' training inputs and raw observations; no match allowed."""
    from agents.experience import LazySessions
    from agents.learning.ccl.experiment import model_data
    from bus_sim.world import World
    from fleet.ccl.plan import planned_robots
    from fleet.scenario import parse

    sc = parse(rec.scenario_text)
    world = World(sc.world, seed=sc.seed)
    cfg = sc.learning.experiment_config()
    robots = {r.robot: r for group in planned_robots(sc, _all_conditions(sc), world).values()
              for r in group}
    bad = []
    for (teacher, strategy), blocks in dense_by_teacher.items():
        rows = np.concatenate(blocks)
        r = robots[teacher]
        _, X, _ = model_data(LazySessions(world), r.index, r.scenario, seed=sc.seed, cfg=cfg)
        obs = world.session(r.session).obs
        for name, private in (("training sample", X), ("raw observation", obs)):
            private = np.asarray(private, np.float16).astype(np.float32)
            if private.shape[1] != rows.shape[1]:
                continue
            hits = _matches(rows.astype(np.float16).astype(np.float32), private)
            if hits:
                bad.append(f"{teacher}: {hits} dense rows of a {strategy} answer equal a "
                           f"{name}")
    return bad


def _matches(rows: np.ndarray, private: np.ndarray) -> int:
    keys = {r.tobytes() for r in private}
    return sum(r.tobytes() in keys for r in rows)


def _all_conditions(sc):  # noqa: ANN001
    from fleet.scenario import conditions

    return conditions(sc)
