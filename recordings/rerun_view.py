"""A Rerun view of a fleet (live or converted): robots, links, bytes, accuracy, campus, events.

Every temporal log sets the timelines explicitly — `bus_time` (when the message was sent),
`stage` (the experiment stage it belongs to) and, in a living fleet, `virtual_time` (the tick
the stage number names) — and Rerun's automatic `log_time` is off, so nothing is stamped with
a stage carried over from an earlier call.
"""

from __future__ import annotations

import functools
import math
import re
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from recordings import rerun_layout as L
from recordings.fleet_meta import Campus, Plan
from recordings.rerun_campus import (
    campus_bounds,
    draw_campus,
    end_link,
    log_encounter,
    log_link,
    log_pose,
    log_scalar,
)

Warn = Callable[[str], None]


def _rr():
    try:
        import rerun
    except ImportError as e:  # the Rerun SDK is an optional extra
        raise RuntimeError("Rerun views need the rerun-sdk: pip install -e '.[rerun]'") from e
    return rerun


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)


def _guarded(fn):
    """Live views fail softly: the first error disables the view with one warning line."""

    @functools.wraps(fn)
    def wrapper(self: FleetView, *args: Any, **kwargs: Any) -> Any:
        if self.rec is None:
            return None
        with self._lock:
            try:
                return fn(self, *args, **kwargs)
            except Exception as e:  # noqa: BLE001 - the run must not die with its view
                if not self.soft:
                    raise
                self.disable(f"the Rerun view stopped ({type(e).__name__}: {e})")
                return None

    return wrapper


def kb(n: float) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e6 else (f"{n / 1e3:.1f} kB" if n >= 1e3 else f"{n:.0f} B")


def _ring(centre: tuple[float, float], r: float, n: int = 40) -> list[tuple[float, float]]:
    return [(centre[0] + r * math.cos(2 * math.pi * k / n),
             centre[1] + r * math.sin(2 * math.pi * k / n)) for k in range(n + 1)]


class FleetView:
    """One Rerun recording of a fleet, written to a file (`save`) or an open gRPC sink.

    `mode` ("ccl", "sweep", "dsi", "living") picks the application id and the default
    blueprint; `span` fixes the plots' time axes to the run's whole range and `bounds` the
    2-D views (a converted recording knows both before it logs anything).
    `soft=True` (the live view): an error disables the view and `warn` gets one line instead
    of the run failing. `fleet.view.live.open_view` makes a live one.
    """

    def __init__(self, run_id: str, *, mode: str = "ccl", save: str | Path | None = None,
                 url: str | None = None, soft: bool = False, warn: Warn = _stderr,
                 campus: Campus | None = None, plan: Plan | None = None,
                 span: L.Span | None = None) -> None:
        rr = _rr()
        self.rr, self.soft, self.warn = rr, soft, warn
        self.mode = mode if mode in L.MODES else "ccl"
        self._lock = threading.RLock()
        self.rec: Any = rr.RecordingStream(L.app_id(self.mode), recording_id=run_id)
        self.rec.set_log_time_enabled(False)  # bus_time, stage (and virtual_time) only
        self.plan: Plan | None = plan
        self.dsi = self.mode == "dsi"
        self.clock: dict[int, float] = {}  # living fleet: tick -> virtual seconds
        self._robots: list[str] = []
        self._pos: dict[str, tuple[float, float]] = {}
        self._bytes: dict[tuple[str, str], int] = defaultdict(int)
        self._sent: dict[str, int] = defaultdict(int)  # robot -> knowledge-transfer bytes sent
        self._traffic_stage = -1  # the stage of the last message (the traffic's totals)
        self._traffic_t = 0
        self._stage0, self._t0 = 0, 0  # the first message's stage and time
        self._dirty = False  # a message since the running totals were last logged
        self._stage_bytes: dict[int, int] = defaultdict(int)
        self._series: set[str] = set()
        self._conditions: list[str] = []
        self._failed: dict[str, list[str]] = defaultdict(list)
        self._last_t = 0
        self._last_stage = 0
        bp = self._blueprint(campus, span)
        if save is not None:
            self.rec.save(str(save), default_blueprint=bp)
        elif url is not None:
            self.rec.connect_grpc(url, default_blueprint=bp)

    def _blueprint(self, campus: Campus | None, span: L.Span | None):
        robots = [r.id for r in self.plan.robots] if self.plan is not None else []
        return L.blueprint(self.mode, span=span, has_campus=campus is not None or span is None,
                           campus=campus_bounds(campus) if campus is not None else None,
                           graph=self._graph_bounds(robots) if robots else None)

    def _graph_bounds(self, robots: list[str]) -> L.Bounds:
        pos = L.positions(self._with_supervisor(robots), self.plan)
        xs, ys = [p[0] for p in pos.values()], [p[1] for p in pos.values()]
        return (min(xs) - 0.9, max(xs) + 0.9, min(ys) - 0.8, max(ys) + 0.8)

    # ----------------------------------------------------------------- plumbing
    def disable(self, why: str) -> None:
        """Stop logging; say so once, with the alternative."""
        if self.rec is None:
            return
        rec, self.rec = self.rec, None
        self.warn(f"warning: {why}; the run goes on without it (use --rerun-save FILE to "
                  "write the view to a file instead)")
        try:
            rec.disconnect()
        except Exception:  # noqa: BLE001, S110 - already failing; nothing more to say
            pass

    def _at(self, t_ns: int | None, stage: int | None) -> None:
        t = int(t_ns) if t_ns is not None else time.time_ns()
        self._last_t = max(self._last_t, t)
        self._last_stage = max(self._last_stage, int(stage or 0))
        self.rec.set_time(L.BUS_TIME, timestamp=np.datetime64(t, "ns"))
        self.rec.set_time(L.STAGE, sequence=int(stage or 0))
        if self.clock:  # a living fleet's stage is its tick
            self.rec.set_time(L.VIRTUAL_TIME, duration=self.clock.get(
                int(stage or 0), max(self.clock.values()) if stage else 0.0))

    def _log(self, path: str, what: Any, t_ns: int | None, stage: int | None) -> None:
        self._at(t_ns, stage)
        self.rec.log(path, what)

    def _style(self, path: str, name: str, colour: tuple[int, int, int], *,
               points: bool = False, lines: bool = True, step: bool = False,
               marker: str = "Circle", size: float = 4, width: float = 2) -> None:
        """Series name and colour, once per series (static)."""
        if path in self._series:
            return
        self._series.add(path)
        rr = self.rr
        if points:
            self.rec.log(path, rr.SeriesPoints(names=name, colors=[colour], markers=marker,
                                               marker_sizes=size), static=True)
        if lines:
            self.rec.log(path, rr.SeriesLines(names=name, colors=[colour], widths=width,
                                              interpolation_mode="StepAfter" if step else None),
                         static=True)

    def colour(self, robot: str) -> tuple[int, int, int]:
        return L.robot_colour(self.plan, robot)

    # ----------------------------------------------------------------- the plan and campus
    @_guarded
    def start(self, plan: Plan | None, campus: Campus | None = None,
              t_ns: int | None = None) -> None:
        """What the run will be: robots at their places, the stage schedule, the campus."""
        self.plan = plan
        if plan is not None:
            mode = "living" if plan.mode == "living" else self.mode
            if mode != self.mode:  # a live view learns its mode from the plan
                self.mode = mode
                self.rec.send_blueprint(self._blueprint(campus, None), make_active=True)
            self._place([r.id for r in plan.robots], t_ns)
            lines = [f"stage {s.stage}: {s.what}" for s in plan.stages] or [
                f"{', '.join(r.id for r in plan.robots)} meet whoever comes in range"]
            self._log(L.EVENTS, self.rr.TextLog(
                f"plan ({plan.mode}, {len(plan.robots)} robots): " + "; ".join(lines)[:2000]
                + (" (inferred from the messages)" if plan.inferred else ""), level="INFO"),
                t_ns, 0)
        if campus is not None:
            draw_campus(self.rec, campus, self.colour)

    def _with_supervisor(self, robots: list[str]) -> list[str]:
        sweep = any(re.match(r"^j\d+-", r) for r in robots)  # drivers: supervisor-jN
        if self.mode == "living" or sweep or any(
                L.role_in(self.plan, r) in L.CONTROL_ROLES for r in robots):
            return robots
        return ["supervisor", *robots]

    def _place(self, robots: list[str], t_ns: int | None, stage: int = 0) -> None:
        new = [r for r in robots if r not in self._robots and r not in ("everyone", "")]
        if not new:
            return
        self._robots = self._with_supervisor(self._robots + new)
        self._pos = L.positions(self._robots, self.plan)
        self._draw_robots(t_ns, stage)

    def _label(self, robot: str) -> str:
        """A node's label: its id, what it sent and got robot to robot, whether it failed."""
        text = robot + (f" FAILED ({self._failed[robot][0]})" if self._failed.get(robot) else "")
        if L.role_in(self.plan, robot) in L.CONTROL_ROLES or self.mode == "living":
            return text  # a living fleet's bytes per robot have their own plot
        sent = self._sent.get(robot, 0)
        got = sum(n for (a, b), n in self._bytes.items() if b == robot and a in self._pos
                  and not self._control(a, b))
        if sent or got:  # short lines: labels of neighbouring robots must not run together
            text += f"\nsent {kb(sent)}\ngot {kb(got)}"
        return text

    def _draw_robots(self, t_ns: int | None, stage: int | None) -> None:
        """The nodes, their labels following the totals (temporal: static data would hide
        every later label)."""
        self._log(L.ROBOTS, self.rr.Points2D(
            [self._pos[r] for r in self._robots], radii=0.16,
            labels=[self._label(r) for r in self._robots],
            colors=[self.colour(r) for r in self._robots], show_labels=True), t_ns, stage)

    # ----------------------------------------------------------------- what happens
    @_guarded
    def robot_joined(self, robot: str, t_ns: int | None = None, stage: int = 0,
                     how: str = "liveliness token") -> None:
        self._place([robot], t_ns, stage)
        r = self.plan.robot(robot) if self.plan is not None else None
        what = f" ({r.role}, {', '.join(r.sessions) or 'no session'})" if r else ""
        self._log(L.EVENTS, self.rr.TextLog(f"{robot} joined{what}: {how}", level="INFO"),
                  t_ns, stage)

    @_guarded
    def event(self, text: str, *, t_ns: int | None = None, stage: int = 0,
              level: str = "INFO") -> None:
        self._log(L.EVENTS, self.rr.TextLog(text, level=level), t_ns, stage)

    @_guarded
    def failure(self, robot: str, text: str, *, t_ns: int | None = None, stage: int = 0,
                level: str = "ERROR", accuracy: float | None = None, mark: str = "") -> None:
        """Something failed at `robot`: an ERROR (or WARN) event, a red ring on the graph,
        and (with the accuracy it left) a red cross on the accuracy plot at its stage.
        `mark`: what the node's label says in brackets (default: the stage)."""
        rr = self.rr
        self._place([robot], t_ns, stage)
        self._log(L.EVENTS, rr.TextLog(text, level=level), t_ns, stage)
        self._failed[robot].append(mark or f"stage {stage}")
        self._draw_robots(t_ns, stage)
        if robot in self._pos:
            self._log(f"{L.FAILED}/{L.path_part(robot)}", rr.LineStrips2D(
                [_ring(self._pos[robot], 0.3)], colors=[L.RED], radii=0.025), t_ns, stage)
        if accuracy is not None:
            self._style(f"{L.FAILURES}/top1", "failed stage", L.RED, points=True, lines=False,
                        marker="Cross", size=9)
            self._log(f"{L.FAILURES}/top1", rr.Scalars(float(accuracy)), t_ns, stage)

    @_guarded
    def stage_report(self, stage: int, student: str, accuracy: float, macro: float, *,
                     t_ns: int | None = None, condition: str = "", detail: str = "") -> None:
        """A student's (or DSI node's) accuracy after a stage: two series and an event."""
        base = f"{L.ACCURACY}/{L.path_part(student)}"
        label = f"{student} {condition}".strip()
        if condition:  # a sweep: one colour per condition, macro in its own plot
            base += f"/{L.path_part(condition)}"
            if condition not in self._conditions:
                self._conditions.append(condition)
            colour = L.condition_colour(self._conditions.index(condition))
            macro_path = f"{L.MACRO}/{L.path_part(student)}/{L.path_part(condition)}"
            macro_colour = colour
        else:
            colour = self.colour(student)
            macro_path, macro_colour = f"{base}/macro", L.lighter(colour)
        self._style(f"{base}/top1", f"{label} top-1", colour, points=True, step=True,
                    width=3)
        self._style(macro_path, f"{label} macro", macro_colour, points=True, step=True,
                    marker="Diamond", width=1.5)
        self._log(f"{base}/top1", self.rr.Scalars(float(accuracy)), t_ns, stage)
        self._log(macro_path, self.rr.Scalars(float(macro)), t_ns, stage)
        self._log(L.EVENTS, self.rr.TextLog(
            f"stage {stage}: {label} top-1 {accuracy:.3f}, macro {macro:.3f}"
            + (f" ({detail})" if detail else ""), level="INFO"), t_ns, stage)

    @_guarded
    def samples(self, total: int, *, t_ns: int | None = None, stage: int = 0) -> None:
        """DSI: samples in the aggregator's total after a statistics message."""
        self._style(L.DSI_SAMPLES, "aggregator total (samples)", self.colour("aggregator"),
                    step=True, points=True)
        self._log(L.DSI_SAMPLES, self.rr.Scalars(float(total)), t_ns, stage)

    def _control(self, src: str, dst: str) -> bool:
        return any(L.role_in(self.plan, r) in L.CONTROL_ROLES for r in (src, dst))

    @_guarded
    def message(self, t_ns: int, src: str, dst: str, kind: str, nbytes: int, stage: int,
                seq: int = -1) -> None:
        """One message: its link's arrow and cumulative bytes, its size, its text line.
        A message to `everyone` (a broadcast) is a ring around its sender, not a robot."""
        rr = self.rr
        self._place([src, dst], t_ns, stage)
        control = self._control(src, dst)
        self._carry(t_ns, stage)
        kind = L.CONTROL if control else L.KT
        for key, path in (((src, dst), f"{kind}/{L.path_part(src)}/{L.path_part(dst)}"),
                          (("control" if control else "kt", ""), f"{kind}/all")):
            if key not in self._bytes and stage > self._stage0:
                # A running total starts at 0 at the run's first stage, not where bytes began.
                self._log(path, rr.Scalars(0.0), self._t0, self._stage0)
        self._bytes[(src, dst)] += nbytes
        if not control:
            self._sent[src] += nbytes
        total = self._bytes[(src, dst)]
        self._bytes[("control" if control else "kt", "")] += nbytes  # all links of the kind
        part = f"{L.path_part(src)}/{L.path_part(dst)}"
        colour = self.colour(src)
        cum = f"{L.CONTROL if control else L.KT}/{part}"
        name = f"{src} -> {dst}" if L.is_robot(self.plan, dst) or control \
            else f"{src} -> all (broadcast)"
        self._style(cum, name, colour, step=True)
        every = f"{L.CONTROL if control else L.KT}/all"
        self._style(every, "all links" if control else "all robot -> robot links",
                    L.WHITE, step=True, width=1)
        size = f"{L.SIZES}/{part}"
        self._style(size, name, colour, points=True, lines=False)
        self._log(size, rr.Scalars(float(nbytes)), t_ns, stage)
        self._log(L.MESSAGES, rr.TextLog(
            f"stage {stage}: {src} -> {dst} {kind} {nbytes} B" + (f" #{seq}" if seq >= 0 else ""),
            level="DEBUG" if control else "INFO"), t_ns, stage)
        if src in self._pos and dst in self._pos:
            self._arrow(src, dst, total, control, colour, t_ns, stage)
        elif src in self._pos:  # a broadcast
            self._log(f"{L.BROADCAST}/{L.path_part(src)}", rr.LineStrips2D(
                [_ring(self._pos[src], 0.24)], colors=[(*colour, 200)],
                radii=0.004 + 0.006 * float(np.log10(1 + total))), t_ns, stage)
        if not control:
            self._draw_robots(t_ns, stage)
        self._stage_bytes[stage] += nbytes
        top = max(self._stage_bytes)
        self._log(L.BY_STAGE, rr.BarChart(
            np.array([self._stage_bytes.get(s, 0) for s in range(top + 1)], dtype=np.float64),
            color=(120, 160, 220)), t_ns, stage)

    def _arrow(self, src: str, dst: str, total: int, control: bool,
               colour: tuple[int, int, int], t_ns: int, stage: int) -> None:
        rr = self.rr
        (ax, ay), (bx, by) = self._pos[src], self._pos[dst]
        dx, dy = bx - ax, by - ay
        d = max(float(np.hypot(dx, dy)), 1e-9)
        ux, uy = dx / d, dy / d
        off = (-uy * 0.06, ux * 0.06)  # A -> B and B -> A side by side
        start = (ax + ux * 0.2 + off[0], ay + uy * 0.2 + off[1])
        self._log(f"{L.LINKS}/{L.path_part(src)}/{L.path_part(dst)}", rr.Arrows2D(
            origins=[start], vectors=[(dx - 2 * 0.2 * ux, dy - 2 * 0.2 * uy)],
            radii=0.008 if control else 0.004 + 0.012 * float(np.log10(1 + total / 1e3)),
            colors=[(*colour, 70 if control else 255)]), t_ns, stage)

    def _carry(self, t_ns: int, stage: int) -> None:
        """Stage by stage: when a message of a later stage comes, every link's running total
        is logged once at the stage that ended (its value after that stage), so that each
        series has one point per stage and runs over every stage."""
        if self._traffic_stage < 0:
            self._stage0, self._t0 = stage, t_ns
        if stage > self._traffic_stage:
            self.flush_traffic()
            self._traffic_stage = stage
        self._traffic_t, self._dirty = t_ns, True

    def flush_traffic(self) -> None:
        """Log every link's running total at the current stage (the traffic's last)."""
        if not self._dirty or self.rec is None:
            return
        self._dirty = False
        for (src, dst), n in list(self._bytes.items()):
            if dst == "":
                path = f"{L.CONTROL if src == 'control' else L.KT}/all"
            else:
                kind = L.CONTROL if self._control(src, dst) else L.KT
                path = f"{kind}/{L.path_part(src)}/{L.path_part(dst)}"
            self._log(path, self.rr.Scalars(float(n)), self._traffic_t, self._traffic_stage)

    @_guarded
    def totals(self, markdown: str, t_ns: int | None = None, stage: int = 0) -> None:
        """The run's totals: static, so that every timeline shows them."""
        self.flush_traffic()
        self.rec.log(L.TOTALS, self.rr.TextDocument(markdown, media_type="text/markdown"),
                     static=True)

    @_guarded
    def outcome(self, status: str, detail: str = "", *, t_ns: int | None = None,
                stage: int | None = None) -> None:
        """The run's end: after everything else, at the last stage seen unless told."""
        level = "INFO" if status == "ok" else "ERROR"
        self._log(L.EVENTS, self.rr.TextLog(f"run {status}" + (f": {detail}" if detail else ""),
                                            level=level), t_ns or self._last_t + 1,
                  self._last_stage if stage is None else stage)

    # ----------------------------------------------------------------- robots that move
    @_guarded
    def log_pose(self, robot: str, t_s: float, x: float, y: float,
                 heading: float | None = None) -> None:
        """A robot's position (NCLT local frame, x north, y east, m) at virtual time t_s."""
        log_pose(self.rec, robot, t_s, x, y, heading, self.colour(robot))

    @_guarded
    def log_encounter(self, t_s: float, a: str, b: str, xy_a: tuple[float, float],
                      xy_b: tuple[float, float], text: str = "") -> None:
        """Two robots in range of each other at virtual time t_s: a line and an event."""
        log_encounter(self.rec, t_s, a, b, xy_a, xy_b, text)

    @_guarded
    def log_link(self, t_s: float, a: str, b: str, xy_a: tuple[float, float],
                 xy_b: tuple[float, float], carried: int, *, active: bool) -> None:
        """An encounter at virtual time t_s: a line between the two robots, as wide as the
        bytes it has carried so far and bright while bytes flow now."""
        log_link(self.rec, t_s, a, b, xy_a, xy_b, carried, active)

    @_guarded
    def end_link(self, t_s: float, a: str, b: str, text: str, *, carried: int) -> None:
        """The encounter is over: its line goes, one line in the encounters log says what it
        carried (DEBUG when nothing)."""
        end_link(self.rec, t_s, a, b, text, level="INFO" if carried else "DEBUG")

    @_guarded
    def log_series(self, path: str, name: str, t_s: float, value: float,
                   colour: tuple[int, int, int], *, width: float = 2) -> None:
        """One value of a named series on the virtual_time timeline."""
        self._style(path, name, colour, step=True, width=width)
        log_scalar(self.rec, t_s, path, value)

    # ----------------------------------------------------------------- the end
    def close(self, timeout_s: float = 10.0) -> None:
        """Flush and disconnect; a live view that cannot flush warns instead of raising."""
        if self.rec is None:
            return
        with self._lock:
            try:
                self.flush_traffic()
            except Exception:  # noqa: BLE001, S110 - closing a view must not fail
                pass
            rec, self.rec = self.rec, None
            try:
                rec.flush(timeout_sec=timeout_s)
                rec.disconnect()
            except Exception as e:  # noqa: BLE001
                if not self.soft:
                    raise
                self.rec = rec
                self.disable(f"the Rerun viewer did not take the data ({e})")
