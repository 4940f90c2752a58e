"""The designed Rerun view of a fleet: entity paths, colours, node positions, the blueprint."""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from recordings.fleet_meta import Plan, role_of

if TYPE_CHECKING:
    import rerun.blueprint as rrb

APP_ID = "ccl-fleet"
# Timelines: when a message was sent (ns since the epoch), the experiment stage it belongs to,
# and the simulated clock of robots that move (seconds; the living-fleet scenarios).
BUS_TIME, STAGE, VIRTUAL_TIME = "bus_time", "stage", "virtual_time"

# Entity paths (docs/recordings.md lists them).
ROBOTS = "fleet/robots"  # robots at fixed positions, coloured by role
LINKS = "fleet/links"  # fleet/links/<src>/<dst>: one arrow, width and label by bytes
KT = "traffic/kt"  # traffic/kt/<src>/<dst>: cumulative bytes between robots
CONTROL = "traffic/control"  # traffic/control/<src>/<dst>: cumulative supervisor bytes
SIZES = "traffic/size"  # traffic/size/<src>/<dst>: the size of each message
MESSAGES = "traffic/messages"  # one text line per message
BY_STAGE = "traffic/by_stage"  # bar chart: bytes per stage
TOTALS = "summary/totals"  # markdown: totals per stage, kind and link
ACCURACY = "accuracy"  # accuracy/<student>/<condition>/top1|macro
DSI_SAMPLES = "dsi/samples"  # samples the aggregator's total holds
EVENTS = "events"
CAMPUS = "campus"  # campus/cells, campus/classes, campus/tracks/<robot>, campus/starts/<robot>,
# campus/legend, campus/robots/<robot> (virtual_time), campus/encounters (virtual_time)

ROLE_COLOURS = {"supervisor": (160, 160, 160), "student": (66, 135, 245),
                "teacher": (245, 158, 66), "dsi": (80, 200, 120), "aggregator": (200, 80, 160)}
TRACK_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
                 (148, 103, 189), (140, 86, 75), (227, 119, 194), (188, 189, 34),
                 (23, 190, 207), (127, 127, 127)]


def path_part(name: str) -> str:
    """A robot id or condition as one entity-path part (ids are already [A-Za-z0-9_-])."""
    return re.sub(r"[^A-Za-z0-9_\-.=]", "_", name)


def shade(rgb: tuple[int, int, int], k: int) -> tuple[int, int, int]:
    """The k-th variant of a colour (alternately lighter and darker), to tell series apart."""
    f = [1.0, 0.7, 1.25, 0.5, 1.45, 0.85, 1.1][k % 7]
    return tuple(max(0, min(255, int(c * f))) for c in rgb)  # type: ignore[return-value]


def role_in(plan: Plan | None, robot: str) -> str:
    r = plan.robot(robot) if plan is not None else None
    return r.role if r is not None else role_of(robot)


def robot_colour(plan: Plan | None, robot: str) -> tuple[int, int, int]:
    return ROLE_COLOURS.get(role_in(plan, robot), ROLE_COLOURS["teacher"])


def _group(plan: Plan | None, robot: str) -> int:
    r = plan.robot(robot) if plan is not None else None
    if r is not None:
        return r.scenario
    m = re.match(r"^(?:supervisor-)?j(\d+)-?", robot)
    return int(m.group(1)) if m else 0


def positions(robots: list[str], plan: Plan | None) -> dict[str, tuple[float, float]]:
    """Fixed node positions: per fleet a hub (student or aggregator) with its peers on an arc
    below it, the supervisor above; several fleets of a sweep side by side."""
    groups = sorted({_group(plan, r) for r in robots if role_in(plan, r) != "supervisor"}) or [0]
    col = {g: i for i, g in enumerate(groups)}
    out: dict[str, tuple[float, float]] = {}
    spokes: dict[int, list[str]] = {}
    for r in robots:
        role, g = role_in(plan, r), _group(plan, r)
        gx = 3.2 * col.get(g, len(col))
        if role in ("student", "aggregator"):
            out[r] = (gx, 0.0)
        elif role == "supervisor":
            sweep_driver = r != "supervisor"
            mid = 3.2 * (len(groups) - 1) / 2
            out[r] = (gx if sweep_driver else mid, -1.2 if sweep_driver else -1.5)
        else:
            spokes.setdefault(g, []).append(r)
    for g, peers in spokes.items():
        gx = 3.2 * col.get(g, len(col))
        hub = any(role_in(plan, r) in ("student", "aggregator") and _group(plan, r) == g
                  for r in robots)
        n = len(peers)
        for i, r in enumerate(sorted(peers, key=_natural)):
            if hub:  # an arc below the hub
                a = math.radians(20 + 140 * (i + 0.5) / n)
                out[r] = (gx - 1.8 * math.cos(a), 1.6 * math.sin(a))
            else:  # peer to peer: a ring
                a = 2 * math.pi * i / n
                out[r] = (gx + 1.3 * math.sin(a), 1.3 * math.cos(a) - 0.2)
    return out


def _natural(s: str) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def living_blueprint() -> rrb.Blueprint:
    """A living fleet: the campus with the robots moving and their encounters lighting up,
    every robot's accuracy over virtual time, the bytes, the events."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="campus: robots moving, encounters (north up)",
                              origin=CAMPUS),
            rrb.Vertical(
                rrb.TimeSeriesView(name="accuracy per robot over virtual time", origin=ACCURACY,
                                   axis_y=rrb.ScalarAxis(range=(0.0, 1.0))),
                rrb.TimeSeriesView(name="knowledge-transfer bytes of the fleet, cumulative",
                                   origin=f"{KT}/fleet"),
                rrb.Tabs(rrb.TextLogView(name="events", origin=EVENTS),
                         rrb.TextDocumentView(name="totals", origin=TOTALS), active_tab=0)),
            column_shares=[1.4, 1.0]),
        rrb.TimePanel(timeline=VIRTUAL_TIME, state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        auto_views=False,
    )


def blueprint(*, campus: bool = True, dsi: bool = False, living: bool = False) -> rrb.Blueprint:
    """The default layout: who talks to whom and the campus; bytes over time (knowledge
    transfer apart from control); accuracy; totals; tabs for events, messages, sizes."""
    import rerun.blueprint as rrb

    if living:
        return living_blueprint()

    step_axis = rrb.TimeAxis(link="LinkToGlobal")
    left = [rrb.Spatial2DView(name="who talks to whom (bytes on each arrow)", origin="fleet")]
    if campus:
        left.append(rrb.Spatial2DView(name="campus: classes and sessions (north up)",
                                      origin=CAMPUS))
    acc = "node accuracy (DSI: W adopted)" if dsi else "student accuracy after each stage"
    middle = [
        rrb.TimeSeriesView(name="knowledge-transfer bytes, cumulative (robot -> robot)",
                           origin=KT, axis_x=step_axis,
                           plot_legend=rrb.PlotLegend(corner="LeftTop")),
        rrb.TimeSeriesView(name="control bytes, cumulative (supervisor <-> robot)",
                           origin=CONTROL, axis_x=step_axis,
                           plot_legend=rrb.PlotLegend(corner="LeftTop")),
        rrb.TimeSeriesView(name=acc, origin=ACCURACY, axis_x=step_axis,
                           axis_y=rrb.ScalarAxis(range=(0.0, 1.0)),
                           plot_legend=rrb.PlotLegend(corner="LeftTop")),
    ]
    import rerun.blueprint.encodings as rbe

    columns = rrb.TextLogColumns(  # stage and time, level, text: the entity path is implied
        timeline_columns=[rbe.TimelineColumn(STAGE), rbe.TimelineColumn(BUS_TIME)],
        text_log_columns=[rbe.TextLogColumn("EntityPath", visible=False),
                          rbe.TextLogColumn("LogLevel"), rbe.TextLogColumn("Body")])
    tabs = [rrb.TextLogView(name="events", origin=EVENTS, columns=columns),
            rrb.TextLogView(name="messages", origin=MESSAGES, columns=columns),
            rrb.TimeSeriesView(name="message sizes (bytes)", origin=SIZES, axis_x=step_axis),
            rrb.BarChartView(name="bytes per stage", origin=BY_STAGE)]
    if dsi:
        tabs.append(rrb.TimeSeriesView(name="samples in the aggregator's total",
                                       origin=DSI_SAMPLES, axis_x=step_axis))
    right = [rrb.TextDocumentView(name="totals per stage, kind and link", origin=TOTALS),
             rrb.Tabs(*tabs, active_tab=0)]
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*middle), rrb.Vertical(*right),
                       column_shares=[1.0, 1.2, 1.0]),
        rrb.TimePanel(timeline=BUS_TIME, state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        auto_views=False,
    )
