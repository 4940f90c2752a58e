"""The designed Rerun view of a fleet: entity paths, one colour per robot, node positions, and
one application id and blueprint per mode (CCL, sweep, DSI, living fleet)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from recordings.fleet_meta import Plan, role_of

if TYPE_CHECKING:
    import rerun.blueprint as rrb

MODES = ("ccl", "sweep", "dsi", "living")
APP_PREFIX = "ccl-fleet"  # application id `ccl-fleet-<mode>`: the viewer keeps a layout per id
# Timelines: when a message was sent (ns since the epoch), the experiment stage it belongs to,
# and the simulated clock of robots that move (seconds; the living-fleet scenarios).
BUS_TIME, STAGE, VIRTUAL_TIME = "bus_time", "stage", "virtual_time"

# Entity paths (docs/recordings.md lists them).
FLEET = "fleet"
ROBOTS = "fleet/robots"  # robots at fixed positions, each in its colour
LINKS = "fleet/links"  # fleet/links/<src>/<dst>: one arrow, width by bytes
BROADCAST = "fleet/broadcast"  # fleet/broadcast/<src>: a ring: what a robot sent to everyone
FAILED = "fleet/failed"  # fleet/failed/<robot>: a red ring and what failed
KT = "traffic/kt"  # traffic/kt/<src>/<dst>: cumulative bytes between robots
CONTROL = "traffic/control"  # traffic/control/<src>/<dst>: cumulative supervisor bytes
SIZES = "traffic/size"  # traffic/size/<src>/<dst>: the size of each message
MESSAGES = "traffic/messages"  # one text line per message
BY_STAGE = "traffic/by_stage"  # bar chart: bytes per stage
RECEIVED = "traffic/received"  # living: traffic/received/<robot>, KT bytes it asked for
TOTALS = "summary/totals"  # markdown: totals per stage, kind and link
ACCURACY = "accuracy"  # accuracy/<student>[/<condition>]/top1|macro
MACRO = "macro"  # sweep: macro/<student>/<condition>
FAILURES = "failures"  # failures/top1: a red cross on the accuracy plot where a stage failed
DSI_SAMPLES = "dsi/samples"  # samples the aggregator's total holds
EVENTS = "events"  # what happened: plan, joins, stages, failures (WARN/ERROR), the outcome
ENCOUNTERS = "log/encounters"  # living: one line per encounter, at its end
CAMPUS = "campus"  # campus/cells, campus/classes, campus/tracks/<robot>, campus/starts/<robot>,
# campus/legend, campus/robots/<robot> (virtual_time), campus/encounters (virtual_time)

CONTROL_ROLES = ("supervisor", "clock")  # they drive the run; their links are control
GREY = (150, 150, 150)
WHITE = (235, 235, 235)
RED = (255, 50, 50)
# Distinct hues, one per robot in plan order (Kelly's and Tableau's, no greys and no red:
# grey is the supervisor's, red marks failures).
PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189), (227, 119, 194),
           (188, 189, 34), (23, 190, 207), (140, 86, 75), (255, 187, 120), (152, 223, 138),
           (174, 199, 232), (197, 176, 213), (247, 182, 210), (219, 219, 141), (158, 218, 229),
           (196, 156, 148)]
# Conditions of a sweep (strategy, N) are not robots: their own bright hues (on the dark
# theme), apart from the robots' palette.
CONDITION_COLOURS = [(255, 215, 0), (0, 229, 255), (255, 64, 255), (118, 255, 3),
                     (255, 145, 0), (140, 158, 255), (255, 128, 171), (29, 233, 182)]


def app_id(mode: str) -> str:
    return f"{APP_PREFIX}-{mode if mode in MODES else 'ccl'}"


def path_part(name: str) -> str:
    """A robot id or condition as one entity-path part (ids are already [A-Za-z0-9_-])."""
    return re.sub(r"[^A-Za-z0-9_\-.=]", "_", name)


def role_in(plan: Plan | None, robot: str) -> str:
    r = plan.robot(robot) if plan is not None else None
    if r is not None:
        return r.role
    return "clock" if robot == "clock" else role_of(robot)


def is_robot(plan: Plan | None, robot: str) -> bool:
    """A robot of the fleet (not a broadcast target like `everyone`, not the supervisor)."""
    if plan is not None and plan.robot(robot) is not None:
        return True
    return robot not in ("everyone", "") and role_in(plan, robot) not in CONTROL_ROLES \
        and (plan is None or plan.inferred)


def robot_colour(plan: Plan | None, robot: str) -> tuple[int, int, int]:
    """The robot's colour in every panel: its place in the plan picks a hue."""
    if role_in(plan, robot) in CONTROL_ROLES:
        return GREY
    ids = [r.id for r in plan.robots] if plan is not None else []
    i = ids.index(robot) if robot in ids else len(ids) + sum(map(ord, robot))
    return PALETTE[i % len(PALETTE)]


def condition_colour(k: int) -> tuple[int, int, int]:
    return CONDITION_COLOURS[k % len(CONDITION_COLOURS)]


def lighter(rgb: tuple[int, int, int], f: float = 0.55) -> tuple[int, int, int]:
    return tuple(int(c + (255 - c) * f) for c in rgb)  # type: ignore[return-value]


def _group(plan: Plan | None, robot: str) -> int:
    r = plan.robot(robot) if plan is not None else None
    if r is not None:
        return r.scenario
    m = re.match(r"^(?:supervisor-)?j(\d+)-?", robot)
    return int(m.group(1)) if m else 0


def positions(robots: list[str], plan: Plan | None) -> dict[str, tuple[float, float]]:
    """Fixed node positions: per fleet a hub (student or aggregator) with its peers on an arc
    below it, the supervisor above; peers of a living fleet on a ring; several fleets of a
    sweep side by side."""
    groups = sorted({_group(plan, r) for r in robots if role_in(plan, r) not in CONTROL_ROLES})
    groups = groups or [0]
    col = {g: i for i, g in enumerate(groups)}
    out: dict[str, tuple[float, float]] = {}
    spokes: dict[int, list[str]] = {}
    for r in robots:
        role, g = role_in(plan, r), _group(plan, r)
        gx = 3.2 * col.get(g, len(col))
        if role in ("student", "aggregator"):
            out[r] = (gx, 0.0)
        elif role in CONTROL_ROLES:
            sweep_driver = r.startswith("supervisor-")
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
                out[r] = (gx + 1.4 * math.sin(a), -1.4 * math.cos(a))
    return out


def _natural(s: str) -> list[object]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


@dataclass
class Span:
    """What a view's time axes show: the run's whole range on its main timeline."""

    stages: int = 0  # the last stage
    virtual_s: float = 0.0  # the living fleet's last virtual time


Bounds = tuple[float, float, float, float]  # x0, x1, y0, y1 of a 2-D view


def _bounds(b: Bounds | None):
    import rerun.blueprint as rrb

    if b is None:
        return None
    return rrb.VisualBounds2D(x_range=(b[0], b[1]), y_range=(b[2], b[3]))


def _axis(timeline: str, span: Span | None):
    """The run's whole range, fixed: a plot opens on the run, not on a window at its end."""
    import rerun.blueprint as rrb
    from rerun.blueprint.components import TimeRange

    if span is None:
        return rrb.TimeAxis(link="Independent")
    if timeline == VIRTUAL_TIME:
        end = max(span.virtual_s, 1.0)
        r = TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                      end=rrb.TimeRangeBoundary.absolute(seconds=end * 1.02))
    else:
        r = TimeRange(start=rrb.TimeRangeBoundary.absolute(seq=0),
                      end=rrb.TimeRangeBoundary.absolute(seq=max(span.stages, 1)))
    return rrb.TimeAxis(link="Independent", view_range=r, zoom_lock=False)


def _log_columns(timeline: str):
    import rerun.blueprint as rrb
    import rerun.blueprint.encodings as rbe

    return rrb.TextLogColumns(  # its timeline, level, text: the entity path is implied
        timeline_columns=[rbe.TimelineColumn(timeline)],
        text_log_columns=[rbe.TextLogColumn("EntityPath", visible=False),
                          rbe.TextLogColumn("LogLevel"), rbe.TextLogColumn("Body")])


def _series(name: str, origin: str, timeline: str, span: Span | None, *,
            unit_range: bool = False, legend: bool = False, also: str | None = None):
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(
        name=name, origin=origin, axis_x=_axis(timeline, span),
        contents=["$origin/**", f"+ /{also}/**"] if also else "$origin/**",
        axis_y=rrb.ScalarAxis(range=(0.0, 1.0)) if unit_range else None,
        # The legend sits under the plot's title in the top-right corner, over the headroom
        # the plots leave (accuracy up to 1.0); where robots are keyed by their colour in the
        # graph and on the map, there is none.
        plot_legend=rrb.PlotLegend(corner="RightTop", visible=legend))


def _panels(timeline: str):
    import rerun.blueprint as rrb

    # Following: the cursor at the run's end, so the graph and the map show all of it.
    return [rrb.TimePanel(timeline=timeline, state="collapsed", play_state="following"),
            rrb.SelectionPanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed")]


def _graph(name: str, bounds: Bounds | None):
    import rerun.blueprint as rrb

    return rrb.Spatial2DView(name=name, origin=FLEET, visual_bounds=_bounds(bounds))


def _campus(name: str, bounds: Bounds | None):
    import rerun.blueprint as rrb

    return rrb.Spatial2DView(name=name, origin=CAMPUS, visual_bounds=_bounds(bounds))


GRAPH_NAME = "who talked to whom (arrow width: bytes; red: failed)"
CAMPUS_NAME = "where: simulated campus, each robot's session (north up)"


def blueprint(mode: str, *, span: Span | None = None, campus: Bounds | None = None,
              graph: Bounds | None = None, has_campus: bool = True) -> rrb.Blueprint:
    """The default layout of a mode's recording."""
    return {"living": living_blueprint, "dsi": dsi_blueprint, "sweep": sweep_blueprint}.get(
        mode, ccl_blueprint)(span=span, campus=campus, graph=graph, has_campus=has_campus)


def _tabs(timeline: str, span: Span | None, extra: list | None = None):
    import rerun.blueprint as rrb

    return rrb.Tabs(
        rrb.TextDocumentView(name="totals per stage, kind and link", origin=TOTALS),
        rrb.TextLogView(name="messages", origin=MESSAGES, columns=_log_columns(timeline)),
        *(extra or []),
        _series("control bytes, cumulative (supervisor <-> robot)", CONTROL, timeline, span),
        _series("message sizes (bytes)", SIZES, timeline, span),
        rrb.BarChartView(name="bytes per stage", origin=BY_STAGE), active_tab=0)


def _events(timeline: str):
    """The events log: what happened, failures as ERROR and WARN."""
    import rerun.blueprint as rrb

    return rrb.TextLogView(name="events (failures: ERROR, WARN)", origin=EVENTS,
                           columns=_log_columns(timeline))


def _stage_layout(left: list, middle: list, tabs) -> rrb.Blueprint:
    """The three columns of a mode on the stage timeline (CCL, sweep, DSI): graph and campus,
    the plots, then the events over `tabs`."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*middle),
                       rrb.Vertical(_events(STAGE), tabs), column_shares=[1.0, 1.0, 1.35]),
        *_panels(STAGE), auto_views=False)


def ccl_blueprint(*, span: Span | None = None, campus: Bounds | None = None,
                  graph: Bounds | None = None, has_campus: bool = True) -> rrb.Blueprint:
    """CCL: the graph and the campus; accuracy and bytes per stage; events and tabs."""

    left = [_graph(GRAPH_NAME, graph)]
    if has_campus:
        left.append(_campus(CAMPUS_NAME, campus))
    middle = [
        _series("accuracy per stage: top-1, macro (light)",
                ACCURACY, STAGE, span, unit_range=True, legend=True,
                also=FAILURES),
        _series("knowledge-transfer bytes per link, cumulative",
                KT, STAGE, span)]
    return _stage_layout(left, middle, _tabs(STAGE, span))


def sweep_blueprint(*, span: Span | None = None, campus: Bounds | None = None,
                    graph: Bounds | None = None, has_campus: bool = True) -> rrb.Blueprint:
    """A sweep: one colour per condition (strategy, N) in the accuracy plots."""

    left = [_graph(GRAPH_NAME, graph)]
    if has_campus:
        left.append(_campus(CAMPUS_NAME, campus))
    middle = [
        _series("top-1 per stage, a colour per condition", ACCURACY, STAGE,
                span, unit_range=True, legend=True, also=FAILURES),
        _series("macro accuracy per stage, a colour per condition", MACRO, STAGE,
                span, unit_range=True, legend=True)]
    return _stage_layout(left, middle, _tabs(STAGE, span, [
        _series("knowledge-transfer bytes per link, cumulative", KT, STAGE, span)]))


def dsi_blueprint(*, span: Span | None = None, campus: Bounds | None = None,
                  graph: Bounds | None = None, has_campus: bool = True) -> rrb.Blueprint:
    """DSI (Appendix A): nodes' statistics to the aggregator, node accuracy once W is adopted,
    the samples in the aggregator's total."""

    left = [_graph("who talked to whom (arrow width: bytes; ring: to all)", graph)]
    if has_campus:
        left.append(_campus(CAMPUS_NAME, campus))
    middle = [
        _series("node accuracy with W: top-1, macro (light)", ACCURACY, STAGE, span,
                unit_range=True, also=FAILURES),
        _series("samples in the aggregator's total", DSI_SAMPLES, STAGE, span),
        _series("statistics bytes per link, cumulative", KT, STAGE, span)]
    return _stage_layout(left, middle, _tabs(STAGE, span))


def living_blueprint(*, span: Span | None = None, campus: Bounds | None = None,
                     graph: Bounds | None = None, has_campus: bool = True) -> rrb.Blueprint:
    """A living fleet, on virtual time: the campus with the robots moving and their
    encounters lighting up; every robot's accuracy and the bytes it received over the whole
    run; who talked to whom; the events and the encounters."""
    import rerun.blueprint as rrb

    left = [_campus("where: robots on the simulated campus, encounters in red (north up)",
                    campus)] if has_campus else []
    middle = [
        _series("top-1 per robot over virtual time (white: mean)", ACCURACY,
                VIRTUAL_TIME, span, unit_range=True),
        _series("knowledge-transfer bytes each robot asked for, cumulative", RECEIVED,
                VIRTUAL_TIME, span)]
    right = [_graph("who talked to whom (colours as on the map)", graph),
             rrb.Tabs(
                 _events(VIRTUAL_TIME),
                 rrb.TextLogView(name="encounters (one line each, at its end)",
                                 origin=ENCOUNTERS, columns=_log_columns(VIRTUAL_TIME)),
                 rrb.TextDocumentView(name="totals per stage, kind and link", origin=TOTALS),
                 active_tab=0)]
    return rrb.Blueprint(
        rrb.Horizontal(*([rrb.Vertical(*left)] if left else []), rrb.Vertical(*middle),
                       rrb.Vertical(*right, row_shares=[1.0, 1.0]),
                       column_shares=[1.3, 1.0, 1.0] if left else [1.0, 1.0]),
        *_panels(VIRTUAL_TIME), auto_views=False)
