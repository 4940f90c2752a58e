"""The campus in Rerun: class cells, session tracks with a legend, robots over virtual time.

Map frame: east to the right, north up (Rerun's 2-D y axis points down), metres of the NCLT
local frame. Robots that move are logged on the `virtual_time` timeline.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from recordings import rerun_layout as L
from recordings.fleet_meta import Campus


def xy(p: tuple[float, float]) -> tuple[float, float]:
    """(x north, y east) -> the view's (right, down)."""
    return (p[1], -p[0])


def _legend_layout(campus: Campus) -> tuple[np.ndarray, float, int] | None:
    """The map's extent (x0, y0, x1, y1 in view coordinates), a legend row's height and the
    number of legend rows under it."""
    pts = [xy(p) for t in campus.tracks for s in t.segments for p in s]
    pts += [xy(p) for c in campus.cells for p in (c.corners or [c.centre])]
    if not pts:
        return None
    a = np.array(pts)
    robots = list(dict.fromkeys(t.robot for t in campus.tracks))
    rows = -(-len(robots) // LEGEND_COLUMNS)
    return np.r_[a.min(0), a.max(0)], 0.07 * float(np.ptp(a[:, 1]) or 1.0), rows


LEGEND_COLUMNS = 2


def campus_bounds(campus: Campus) -> tuple[float, float, float, float] | None:
    """The whole map and its legend, with a margin: the view opens on all of it."""
    lay = _legend_layout(campus)
    if lay is None:
        return None
    (x0, y0, x1, y1), h, rows = lay
    bottom = y1 + h * (1.5 + rows)
    mx, my = 0.06 * (x1 - x0), 0.04 * (bottom - y0)
    return (float(x0 - mx), float(x1 + mx), float(y0 - my), float(bottom + my))


def draw_campus(rec: Any, campus: Campus,
                colour: Callable[[str], tuple[int, int, int]]) -> None:
    """Static: cells with their class ids, each robot's tracks (in its colour), a start
    marker, a legend under the map."""
    import rerun as rr

    boxes = [[xy(c) for c in cell.corners + cell.corners[:1]]
             for cell in campus.cells if cell.corners]
    if boxes:
        rec.log(f"{L.CAMPUS}/cells", rr.LineStrips2D(
            boxes, colors=(120, 120, 120, 110), radii=rr.Radius.ui_points(0.5)), static=True)
    if campus.cells:
        rec.log(f"{L.CAMPUS}/classes", rr.Points2D(
            [xy(c.centre) for c in campus.cells], labels=[str(c.id) for c in campus.cells],
            colors=(110, 110, 110), radii=rr.Radius.ui_points(1.0), show_labels=True),
            static=True)
    robots = list(dict.fromkeys(t.robot for t in campus.tracks))
    alpha = 190 if len(campus.tracks) <= 10 else 110  # many sessions on one loop: see through
    for r in robots:
        strips = [[xy(p) for p in seg] for t in campus.tracks if t.robot == r
                  for seg in t.segments]
        if not strips:
            continue
        rec.log(f"{L.CAMPUS}/tracks/{L.path_part(r)}", rr.LineStrips2D(
            strips, colors=(*colour(r), alpha), radii=rr.Radius.ui_points(1.2)), static=True)
        rec.log(f"{L.CAMPUS}/starts/{L.path_part(r)}", rr.Points2D(
            [strips[0][0]], colors=colour(r), radii=rr.Radius.ui_points(5)), static=True)
    lay = _legend_layout(campus)
    if robots and lay is not None:  # rows under the map: a dot and "robot  session"
        (x0, _, x1, y1), h, _ = lay
        w = (x1 - x0) / LEGEND_COLUMNS
        dates = {r: [t.session for t in campus.tracks if t.robot == r] for r in robots}
        rec.log(f"{L.CAMPUS}/legend", rr.Points2D(
            [(x0 + w * (0.5 + i % LEGEND_COLUMNS), y1 + h * (1.5 + i // LEGEND_COLUMNS))
             for i in range(len(robots))],
            colors=[colour(r) for r in robots], radii=rr.Radius.ui_points(6),
            labels=[f"{r}  " + (", ".join(dates[r]) if len(dates[r]) <= 2
                                else f"{len(dates[r])} sessions") for r in robots],
            show_labels=True),
            static=True)


def log_pose(rec: Any, robot: str, t_s: float, x: float, y: float, heading: float | None,
             colour: tuple[int, int, int]) -> None:
    """campus/robots/<robot> at virtual time t_s (a point, and its heading as an arrow)."""
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    p = xy((x, y))
    path = f"{L.CAMPUS}/robots/{L.path_part(robot)}"
    rec.log(path, rr.Points2D([p], colors=colour, radii=rr.Radius.ui_points(7),
                              labels=[robot], show_labels=True))
    if heading is not None:  # NED yaw: 0 = north, pi/2 = east
        v = (8.0 * float(np.sin(heading)), -8.0 * float(np.cos(heading)))
        rec.log(f"{path}/heading", rr.Arrows2D(origins=[p], vectors=[v], colors=colour))
    rec.reset_time()


def log_encounter(rec: Any, t_s: float, a: str, b: str, xy_a: tuple[float, float],
                  xy_b: tuple[float, float], text: str = "") -> None:
    """campus/encounters/<a>/<b>: the two robots joined by a line, and an event."""
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(f"{L.CAMPUS}/encounters/{L.path_part(a)}/{L.path_part(b)}",
            rr.LineStrips2D([[xy(xy_a), xy(xy_b)]], colors=(255, 60, 60),
                            radii=rr.Radius.ui_points(2)))
    rec.log(L.ENCOUNTERS, rr.TextLog(text or f"{a} meets {b}", level="INFO"))
    rec.reset_time()


def log_link(rec: Any, t_s: float, a: str, b: str, xy_a: tuple[float, float],
             xy_b: tuple[float, float], carried: int, active: bool) -> None:
    """campus/encounters/<a>/<b> at virtual time t_s: bright and wide with the bytes carried."""
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    width = 1.0 + 1.5 * float(np.log10(1 + carried))
    colour = (255, 60, 60, 255) if active else (255, 160, 160, 140)
    label = f"{carried / 1e3:.1f} kB" if carried else ""
    rec.log(f"{L.CAMPUS}/encounters/{L.path_part(a)}/{L.path_part(b)}",
            rr.LineStrips2D([[xy(xy_a), xy(xy_b)]], colors=[colour],
                            radii=rr.Radius.ui_points(width), labels=[label] if label else None,
                            show_labels=bool(label)))
    rec.reset_time()


def end_link(rec: Any, t_s: float, a: str, b: str, text: str, level: str = "INFO") -> None:
    """The encounter is over: its line disappears, the encounters log says what it carried."""
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(f"{L.CAMPUS}/encounters/{L.path_part(a)}/{L.path_part(b)}", rr.Clear(recursive=False))
    rec.log(L.ENCOUNTERS, rr.TextLog(text, level=level))
    rec.reset_time()


def log_scalar(rec: Any, t_s: float, path: str, value: float) -> None:
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(path, rr.Scalars(float(value)))
    rec.reset_time()
