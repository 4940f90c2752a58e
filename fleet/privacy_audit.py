"""The full privacy audit of a recording: recordings.privacy, plus rebuilding the world.

No dense x row of a non-oracle answer may equal a training sample of its teacher, and no row
anywhere a raw observation of the teacher's session: the teachers' data are rebuilt from the
recording's scenario and seed (this needs the world, the robots' plan and their learning
code, so it lives here, above the rooms it uses).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.experience import LazySessions
from agents.learning.ccl.experiment import model_data
from bus_sim.world import World
from fleet.ccl.plan import planned_robots
from fleet.conditions import conditions
from fleet.scenario import parse
from recordings.privacy import Audit, audit_recording
from recordings.replay import Recording, load


def audit(path: str | Path, *, check_data: bool = True) -> Audit:
    """Audit a fleet.mcap; with `check_data`, also against the rebuilt private data."""
    rec = load(path)
    out = audit_recording(rec)
    if check_data and out.dense_by_teacher:
        out.violations += compare_with_world(rec, out.dense_by_teacher)
    return out


def compare_with_world(rec: Recording,
                       dense_by_teacher: dict[tuple[str, str], list[np.ndarray]]) -> list[str]:
    """Rebuild the teachers' training inputs and raw observations; no match allowed."""
    sc = parse(rec.scenario_text)
    world = World(sc.world, seed=sc.seed)
    cfg = sc.learning.experiment_config()
    robots = {r.robot: r for group in planned_robots(sc, conditions(sc), world).values()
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
