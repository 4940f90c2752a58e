"""The campus in Rerun: class cells, session tracks with a legend, robots over virtual time.

Map frame: east to the right, north up (Rerun's 2-D y axis points down), metres of the NCLT
local frame. Robots that move are logged on the `virtual_time` timeline.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from recordings import rerun_layout as L
from recordings.fleet_meta import Campus


def xy(p: tuple[float, float]) -> tuple[float, float]:
    """(x north, y east) -> the view's (right, down)."""
    return (p[1], -p[0])


def draw_campus(rec: Any, campus: Campus) -> None:
    """Static: cells with their class ids, each robot's tracks, a start marker, a legend."""
    import rerun as rr

    boxes = [[xy(c) for c in cell.corners + cell.corners[:1]]
             for cell in campus.cells if cell.corners]
    if boxes:
        rec.log(f"{L.CAMPUS}/cells", rr.LineStrips2D(
            boxes, colors=(150, 150, 150, 120), radii=rr.Radius.ui_points(0.5)), static=True)
    if campus.cells:
        rec.log(f"{L.CAMPUS}/classes", rr.Points2D(
            [xy(c.centre) for c in campus.cells], labels=[str(c.id) for c in campus.cells],
            colors=(190, 190, 190), radii=rr.Radius.ui_points(1.5), show_labels=True),
            static=True)
    robots = list(dict.fromkeys(t.robot for t in campus.tracks))
    colour = {r: L.TRACK_COLOURS[i % len(L.TRACK_COLOURS)] for i, r in enumerate(robots)}
    for r in robots:
        strips = [[xy(p) for p in seg] for t in campus.tracks if t.robot == r
                  for seg in t.segments]
        if not strips:
            continue
        rec.log(f"{L.CAMPUS}/tracks/{L.path_part(r)}", rr.LineStrips2D(
            strips, colors=colour[r], radii=rr.Radius.ui_points(1.2)), static=True)
        rec.log(f"{L.CAMPUS}/starts/{L.path_part(r)}", rr.Points2D(
            [strips[0][0]], colors=colour[r], radii=rr.Radius.ui_points(6)), static=True)
    pts = [xy(p) for t in campus.tracks for s in t.segments for p in s]
    pts += [xy(p) for c in campus.cells for p in (c.corners or [c.centre])]
    if robots and pts:  # a legend in rows under the map: a dot and "robot  session"
        a = np.array(pts)
        (x0, y0), (x1, y1) = a.min(0), a.max(0)
        cols = min(2, len(robots))
        w, h = (x1 - x0) / cols, 0.1 * (y1 - y0)
        dates = {r: ", ".join(t.session for t in campus.tracks if t.robot == r)
                 for r in robots}
        rec.log(f"{L.CAMPUS}/legend", rr.Points2D(
            [(x0 + w * (i % cols), y1 + h * (1.5 + i // cols)) for i in range(len(robots))],
            colors=[colour[r] for r in robots], radii=rr.Radius.ui_points(6),
            labels=[f"{r}  {dates[r][:32]}" for r in robots], show_labels=True),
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
    rec.log(L.EVENTS, rr.TextLog(text or f"{a} meets {b}", level="INFO"))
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


def end_link(rec: Any, t_s: float, a: str, b: str, text: str) -> None:
    """The encounter is over: its line disappears, an event says what it carried."""
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(f"{L.CAMPUS}/encounters/{L.path_part(a)}/{L.path_part(b)}", rr.Clear(recursive=False))
    rec.log(L.EVENTS, rr.TextLog(text, level="INFO"))
    rec.reset_time()


def log_encounter_event(rec: Any, t_s: float, text: str) -> None:
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(L.EVENTS, rr.TextLog(text, level="INFO"))
    rec.reset_time()


def log_scalar(rec: Any, t_s: float, path: str, value: float) -> None:
    import rerun as rr

    rec.set_time(L.VIRTUAL_TIME, duration=float(t_s))
    rec.log(path, rr.Scalars(float(value)))
    rec.reset_time()
