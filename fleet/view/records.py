"""Build a run's plan and campus records (recordings.fleet_meta) from its scenario and world."""

from __future__ import annotations

import threading
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from recordings.fleet_meta import (
    Campus,
    Cell,
    Outcome,
    Plan,
    RobotPlan,
    StagePlan,
    Track,
    to_records,
)

if TYPE_CHECKING:
    from agents.config import RobotConfig
    from bus_sim.world import World
    from fleet.scenario import Scenario

GAP_FACTOR = 2.5  # a step longer than this many frame periods is a GPS gap (or a transit)
GAP_JUMP_M = 20.0  # ... and so is a jump longer than this between consecutive frames
SIMPLIFY_M = 1.5  # Douglas-Peucker tolerance of the drawn trajectories

_cache: dict[tuple, tuple[Plan, Campus | None]] = {}
_lock = threading.Lock()


def build_plan(sc: Scenario, cfgs: Iterable[RobotConfig]) -> Plan:
    """The robots of the run (first config of each id) and the stage schedule of each fleet."""
    seen: dict[str, RobotConfig] = {}
    for c in cfgs:
        seen.setdefault(c.robot, c)
    robots = [RobotPlan(id=c.robot, role=c.role, sessions=[s for s in c.session.split(",") if s],
                        scenario=c.scenario, index=c.index) for c in seen.values()]
    stages: list[StagePlan] = []
    if sc.mode == "living":  # no schedule: robots meet when their trajectories bring them close
        return Plan(mode="living", robots=robots, stages=[])
    if sc.mode == "dsi":
        nodes = {r.index - 1: r.id for r in robots if r.role == "dsi"}
        dates = [d for r in robots if r.role == "dsi" for d in r.sessions]
        dates.sort()  # sessions are handed out in date order (fleet/modes/dsi/plan.py)
        assignment = sc.dsi.assignment()
        for i, date in enumerate(dates):
            node = nodes.get(assignment.get(i, -1), "")
            stages.append(StagePlan(i + 1, node, f"session {i} ({date}) -> {node}",
                                    session=date))
        n = len(dates)
        stages.append(StagePlan(n + 1, "", "every node adopts W and reports its accuracy"))
        stages.append(StagePlan(n + 2, "", "shutdown"))
        return Plan(mode="dsi", robots=robots, stages=stages)
    for student in (r for r in robots if r.role == "student"):
        teachers = sorted((r for r in robots if r.role == "teacher"
                           and r.scenario == student.scenario), key=lambda r: r.index)
        stages.append(StagePlan(0, student.id, f"{student.id}: supervised training"))
        for t in teachers:
            stages.append(StagePlan(t.index, student.id, f"{student.id} meets {t.id}", peer=t.id))
        stages.append(StagePlan(len(teachers) + 1, student.id, "shutdown"))
    return Plan(mode="ccl", robots=robots, stages=sorted(stages, key=lambda s: s.stage))


def split_at_gaps(x: np.ndarray, y: np.ndarray, t: np.ndarray) -> list[np.ndarray]:
    """[n, 2] pieces of a trajectory with no GPS gap (or transit) inside any of them."""
    if len(x) == 0:
        return []
    dt = np.diff(t)
    period = float(np.median(dt)) if len(dt) else 0.0
    gap = (dt > GAP_FACTOR * period) | (np.hypot(np.diff(x), np.diff(y)) > GAP_JUMP_M)
    cuts = np.flatnonzero(gap) + 1
    return [p for p in np.split(np.c_[x, y], cuts) if len(p) >= 2]


def simplify(points: np.ndarray, tol: float = SIMPLIFY_M) -> np.ndarray:
    """Douglas-Peucker: the fewest points whose polyline stays within `tol` of the original."""
    keep = np.zeros(len(points), bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = points[b] - points[a]
        rel = points[a + 1:b] - points[a]
        norm = float(np.hypot(*seg))
        d = (np.abs(seg[0] * rel[:, 1] - seg[1] * rel[:, 0]) / norm if norm > 0
             else np.hypot(rel[:, 0], rel[:, 1]))
        i = int(np.argmax(d))
        if d[i] > tol:
            keep[a + 1 + i] = True
            stack += [(a, a + 1 + i), (a + 1 + i, b)]
    return points[keep]


def _points(p: np.ndarray) -> list[tuple[float, float]]:
    return [(round(float(a), 1), round(float(b), 1)) for a, b in p]


def _grid_cells(world: World) -> list[Cell]:
    g = world.grid
    dx, dy = (g.x1 - g.x0) / g.size, (g.y1 - g.y0) / g.size
    centres = g.cell_centres()
    cells = []
    for i in np.flatnonzero(g.cell_to_class >= 0):
        cx, cy = centres[i]
        corners = [(cx - dx / 2, cy - dy / 2), (cx - dx / 2, cy + dy / 2),
                   (cx + dx / 2, cy + dy / 2), (cx + dx / 2, cy - dy / 2)]
        cells.append(Cell(id=int(g.cell_to_class[i]), centre=_points([centres[i]])[0],
                          corners=_points(np.array(corners))))
    return sorted(cells, key=lambda c: c.id)


def _s2_cells(world: World, pattern: int, dates: list[str]) -> list[Cell]:
    """S2 classes have irregular shapes (merged cells): their centroids over these sessions."""
    xs, ys, labels = [], [], []
    for d in dates:
        s = world.session(d)
        xs.append(s.x)
        ys.append(s.y)
        labels.append(world.s2_labels(d, pattern))
    if not labels:
        return []
    x, y, lab = np.concatenate(xs), np.concatenate(ys), np.concatenate(labels)
    return [Cell(id=int(c), centre=_points([[x[lab == c].mean(), y[lab == c].mean()]])[0])
            for c in np.unique(lab)]


def build_campus(sc: Scenario, plan: Plan, world: World | None = None) -> Campus:
    """Class cells and every robot's session trajectories, simplified, split at gaps."""
    from bus_sim.world import World

    world = world or World(sc.world, seed=sc.seed)
    tracks = []
    for r in plan.robots:
        for date in r.sessions:
            s = world.session(date)
            pieces = [simplify(p) for p in split_at_gaps(s.x, s.y, s.t)]
            tracks.append(Track(robot=r.id, session=date, segments=[_points(p) for p in pieces]))
    if sc.mode == "dsi":
        dates = sorted({d for r in plan.robots for d in r.sessions})
        return Campus(partition=f"S2 pattern {sc.dsi.pattern} (class centroids)",
                      cells=_s2_cells(world, sc.dsi.pattern, dates), tracks=tracks)
    g = world.grid
    return Campus(partition=f"grid {g.size}x{g.size}", cells=_grid_cells(world), tracks=tracks)


def build(sc: Scenario, cfgs: Iterable[RobotConfig]) -> tuple[Plan, Campus | None]:
    """Plan and campus of a run; built once per process and run (the live view and the
    results both ask), so that the world's sessions are rendered only once. A campus that
    cannot be built (e.g. real data missing) is None: the run's results never depend on it."""
    cfgs = list(cfgs)
    key = (sc.model_dump_json(), tuple(dict.fromkeys((c.robot, c.session) for c in cfgs)))
    with _lock:  # a second caller waits for the first one's result
        if key not in _cache:
            plan = build_plan(sc, cfgs)
            _cache.clear()
            try:
                campus: Campus | None = build_campus(sc, plan)
            except Exception:  # noqa: BLE001 - a view's map must never fail a run
                campus = None
            _cache[key] = (plan, campus)
        return _cache[key]


def records(sc: Scenario, cfgs: Iterable[RobotConfig], status: str,
            failures: list[dict[str, object]]) -> dict[str, dict[str, str]]:
    """The `plan`, `campus` and `outcome` metadata records of a finished run (its robots'
    configs, its status and failures)."""
    plan, campus = build(sc, cfgs)
    first = failures[0] if failures else {}
    detail = " ".join(str(first.get(k)) for k in ("robot", "error", "exit_code")
                      if first.get(k) is not None)
    return to_records(plan, campus, Outcome(status=status, failures=len(failures),
                                            detail=detail[:300]))
