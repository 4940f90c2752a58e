"""The full privacy audit of a recording: recordings.privacy, plus rebuilding the world.

No dense x row of a non-oracle answer may equal a training sample of its teacher, and no row
anywhere a raw observation of the teacher's session: the teachers' data are rebuilt from the
recording's scenario and seed (this needs the world, the robots' plan and their learning
code, so it lives here, above the rooms it uses). DSI: every DSI node's training frames are
rebuilt from the units the recording shows it was handed; with `allow_raw = false` no raw
statistics row and no column of any Q may be (a multiple of) one of them.

    python -m fleet.replay.privacy RUN/fleet.mcap     # exit 0: no violation; 1: violations
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bus_sim.world import World
from fleet.scenario import Scenario, parse
from fleet.scenario.conditions import conditions
from recordings import privacy
from recordings.privacy import Audit
from recordings.replay import Recording, load

# A Q column is "a feature row" when its cosine with the row is this close to 1: a lone
# one-hot sample gives 1 - 1e-16; the sum of two descriptors of one place stays below 0.999.
COPY_COSINE = 1.0 - 1e-9


def audit(path: str | Path, *, check_data: bool = True) -> Audit:
    """Audit a fleet.mcap; with `check_data`, also against the rebuilt private data."""
    out = privacy.audit(path)
    if check_data and out.dense_by_teacher:
        out.violations += compare_with_world(load(path), out.dense_by_teacher)
    if check_data and (out.dsi_columns or out.dsi_raw):
        out.violations += compare_dsi_with_world(parse(privacy._scenario_text(path)), out)
    return out


def compare_dsi_with_world(sc: Scenario, out: Audit) -> list[str]:
    """Every DSI node's private training frames, rebuilt; none may have left it."""
    from agents.learning.analytic.fleet_data import session_data

    world = World(sc.world, seed=sc.seed)
    rows: dict[str, list[np.ndarray]] = {}
    for node, session, shard in out.dsi_units:
        d = session_data(world, session, world.training_dates[session], sc.dsi, sc.seed, shard)
        rows.setdefault(node, []).append(d.X_train)
    private = {n: _unit(np.concatenate(r).astype(np.float64)) for n, r in rows.items()}
    bad = []
    out.dsi_max_cosine = 0.0
    for (node, seq), (Q, _yy, _n) in sorted(out.dsi_columns.items()):
        P = private.get(node)
        norms = np.linalg.norm(Q, axis=0)
        if P is None or not norms.any():
            continue
        cos = P @ (Q[:, norms > 0] / norms[norms > 0])  # [frames, nonzero columns]
        top = float(cos.max())
        out.dsi_max_cosine = max(out.dsi_max_cosine, top)
        if top >= COPY_COSINE and not out.dsi_allow_raw:
            hits = int((cos.max(axis=0) >= COPY_COSINE).sum())
            bad.append(f"{node}'s statistics #{seq}: {hits} column(s) of Q equal one of its "
                       "training frames")
    for (node, seq), X in sorted(out.dsi_raw.items()):
        P = private.get(node)
        if P is not None and not out.dsi_allow_raw and len(X):
            hits = int(((P @ _unit(X.astype(np.float64)).T).max(axis=0) >= COPY_COSINE).sum())
            bad.append(f"{node}'s statistics #{seq}: {hits} of {len(X)} raw rows are its "
                       "training frames")
    return bad


def _unit(A: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(A, axis=1, keepdims=True)
    return A / np.where(n > 0, n, 1.0)


def compare_with_world(rec: Recording,
                       dense_by_teacher: dict[tuple[str, str], list[np.ndarray]]) -> list[str]:
    """Rebuild the teachers' training inputs and raw observations; no match allowed."""
    from agents.experience import LazySessions
    from agents.learning.ccl.experiment import model_data
    from fleet.modes.ccl.plan import planned_robots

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


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m fleet.replay.privacy RUN/fleet.mcap", file=sys.stderr)
        return 2
    try:
        a = audit(args[0])
    except (OSError, ValueError) as e:
        print(f"privacy audit: {e}", file=sys.stderr)
        return 2
    print(f"{args[0]}: {a.messages} messages, kinds {dict(sorted(a.kinds.items()))}")
    if a.dsi_messages:
        print(f"DSI statistics: {dict(a.dsi_messages)} ({a.dsi_chunked} reassembled from "
              f"chunks), raw feature rows {a.dsi_raw_rows}, allow_raw = {a.dsi_allow_raw}; "
              f"largest cosine of a Q column with a node's own training frame "
              f"{a.dsi_max_cosine if a.dsi_max_cosine is not None else float('nan'):.6f}")
    for v in a.violations:
        print(f"VIOLATION: {v}")
    print("privacy audit: " + ("PASSED" if not a.violations else
                               f"FAILED ({len(a.violations)} violations)"))
    return 1 if a.violations else 0


if __name__ == "__main__":
    sys.exit(main())
