"""A Rerun view of a fleet (live or converted): robots, links, bytes, accuracy, campus, events.

Every temporal log sets both timelines explicitly — `bus_time` (when the message was sent)
and `stage` (the experiment stage it belongs to) — and Rerun's automatic `log_time` is off,
so nothing is stamped with a stage carried over from an earlier call.
"""

from __future__ import annotations

import functools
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
    draw_campus,
    end_link,
    log_encounter,
    log_encounter_event,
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


def _kb(n: float) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e6 else (f"{n / 1e3:.1f} kB" if n >= 1e3 else f"{n:.0f} B")


class FleetView:
    """One Rerun recording of a fleet, written to a file (`save`) or an open gRPC sink.

    `soft=True` (the live view): an error disables the view and `warn` gets one line instead
    of the run failing. `fleet.view.live.open_view` makes a live one.
    """

    def __init__(self, run_id: str, *, save: str | Path | None = None, url: str | None = None,
                 soft: bool = False, warn: Warn = _stderr, dsi: bool = False,
                 campus: bool = True, living: bool = False) -> None:
        rr = _rr()
        self.rr, self.soft, self.warn = rr, soft, warn
        self._lock = threading.RLock()
        self.rec: Any = rr.RecordingStream(L.APP_ID, recording_id=run_id)
        self.rec.set_log_time_enabled(False)  # bus_time and stage are the only clocks
        self.plan: Plan | None = None
        self._dsi, self._campus_panel = dsi, campus
        self.dsi = dsi  # the DSI blueprint (node accuracy, the aggregator's total)
        if save is not None:
            self.rec.save(str(save), default_blueprint=L.blueprint(campus=campus, dsi=dsi,
                                                                   living=living))
        elif url is not None:
            self.rec.connect_grpc(url, default_blueprint=L.blueprint(campus=campus, dsi=dsi,
                                                                     living=living))
        self._robots: list[str] = []
        self._pos: dict[str, tuple[float, float]] = {}
        self._bytes: dict[tuple[str, str], int] = defaultdict(int)
        self._stage_bytes: dict[int, int] = defaultdict(int)
        self._series: set[str] = set()
        self._shades: dict[tuple[str, str], int] = {}  # link -> shade of its sender's colour
        self._last_t = 0
        self._last_stage = 0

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

    def _log(self, path: str, what: Any, t_ns: int | None, stage: int | None) -> None:
        self._at(t_ns, stage)
        self.rec.log(path, what)

    def _style(self, path: str, name: str, colour: tuple[int, int, int], *,
               points: bool = False, lines: bool = True, step: bool = False) -> None:
        """Series name and colour, once per series (static)."""
        if path in self._series:
            return
        self._series.add(path)
        rr = self.rr
        if points:
            self.rec.log(path, rr.SeriesPoints(names=name, colors=[colour], marker_sizes=4),
                         static=True)
        if lines:
            self.rec.log(path, rr.SeriesLines(names=name, colors=[colour], widths=2,
                                              interpolation_mode="StepAfter" if step else None),
                         static=True)

    # ----------------------------------------------------------------- the plan and campus
    @_guarded
    def start(self, plan: Plan | None, campus: Campus | None = None,
              t_ns: int | None = None) -> None:
        """What the run will be: robots at their places, the stage schedule, the campus."""
        self.plan = plan
        if plan is not None:
            self._place([r.id for r in plan.robots], t_ns)
            lines = [f"stage {s.stage}: {s.what}" for s in plan.stages]
            self._log(L.EVENTS, self.rr.TextLog(
                f"plan ({plan.mode}, {len(plan.robots)} robots): " + "; ".join(lines)[:2000]
                + (" (inferred from the messages)" if plan.inferred else ""), level="INFO"),
                t_ns, 0)
        if campus is not None:
            draw_campus(self.rec, campus)

    def _place(self, robots: list[str], t_ns: int | None, stage: int = 0) -> None:
        new = [r for r in robots if r not in self._robots]
        if not new:
            return
        self._robots += new
        sweep = any(re.match(r"^j\d+-", r) for r in self._robots)  # drivers: supervisor-jN
        if not sweep and not any(L.role_in(self.plan, r) == "supervisor" for r in self._robots):
            self._robots.insert(0, "supervisor")
        self._pos = L.positions(self._robots, self.plan)
        rr = self.rr
        self.rec.log(L.ROBOTS, rr.Points2D(
            [self._pos[r] for r in self._robots], radii=0.16, labels=self._robots,
            colors=[L.robot_colour(self.plan, r) for r in self._robots], show_labels=True),
            static=True)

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
    def stage_report(self, stage: int, student: str, accuracy: float, macro: float, *,
                     t_ns: int | None = None, condition: str = "", detail: str = "") -> None:
        """A student's (or DSI node's) accuracy after a stage: two series and an event."""
        base = f"{L.ACCURACY}/{L.path_part(student)}"
        if condition:
            base += f"/{L.path_part(condition)}"
        label = f"{student} {condition}".strip()
        k = sum(1 for s in self._series if s.startswith(L.ACCURACY)) // 2
        colour = L.shade(L.robot_colour(self.plan, student), k)
        self._style(f"{base}/top1", f"{label} top-1", colour, points=True, step=True)
        self._style(f"{base}/macro", f"{label} macro", L.shade(colour, 3), points=True,
                    step=True)
        self._log(f"{base}/top1", self.rr.Scalars(float(accuracy)), t_ns, stage)
        self._log(f"{base}/macro", self.rr.Scalars(float(macro)), t_ns, stage)
        self._log(L.EVENTS, self.rr.TextLog(
            f"stage {stage}: {label} top-1 {accuracy:.3f}, macro {macro:.3f}"
            + (f" ({detail})" if detail else ""), level="INFO"), t_ns, stage)

    @_guarded
    def samples(self, total: int, *, t_ns: int | None = None, stage: int = 0) -> None:
        """DSI: samples in the aggregator's total after a statistics message."""
        self._style(L.DSI_SAMPLES, "aggregator total (samples)", L.ROLE_COLOURS["aggregator"],
                    step=True)
        self._log(L.DSI_SAMPLES, self.rr.Scalars(float(total)), t_ns, stage)

    @_guarded
    def message(self, t_ns: int, src: str, dst: str, kind: str, nbytes: int, stage: int,
                seq: int = -1) -> None:
        """One message: its link's arrow and cumulative bytes, its size, its text line."""
        rr = self.rr
        self._place([src, dst], t_ns, stage)
        control = "supervisor" in (L.role_in(self.plan, src), L.role_in(self.plan, dst))
        self._bytes[(src, dst)] += nbytes
        total = self._bytes[(src, dst)]
        self._bytes[("control" if control else "kt", "")] += nbytes  # all links of the kind
        part = f"{L.path_part(src)}/{L.path_part(dst)}"
        role = L.role_in(self.plan, src)
        shade = self._shades.setdefault((src, dst), sum(
            1 for a, _ in self._shades if L.role_in(self.plan, a) == role))
        colour = L.shade(L.robot_colour(self.plan, src), shade)
        cum = f"{L.CONTROL if control else L.KT}/{part}"
        self._style(cum, f"{src} -> {dst}", colour, step=True)
        self._log(cum, rr.Scalars(float(total)), t_ns, stage)
        every = f"{L.CONTROL if control else L.KT}/all"
        self._style(every, "all links" if control else "all robot -> robot links",
                    (230, 230, 230), step=True)
        self._log(every, rr.Scalars(float(self._bytes[("control" if control else "kt", "")])),
                  t_ns, stage)
        size = f"{L.SIZES}/{part}"
        self._style(size, f"{src} -> {dst}", colour, points=True, lines=False)
        self._log(size, rr.Scalars(float(nbytes)), t_ns, stage)
        self._log(L.MESSAGES, rr.TextLog(
            f"stage {stage}: {src} -> {dst} {kind} {nbytes} B" + (f" #{seq}" if seq >= 0 else ""),
            level="DEBUG" if control else "INFO"), t_ns, stage)
        (ax, ay), (bx, by) = self._pos[src], self._pos[dst]
        dx, dy = bx - ax, by - ay
        d = max(float(np.hypot(dx, dy)), 1e-9)
        ux, uy = dx / d, dy / d
        off = (-uy * 0.07, ux * 0.07)  # A -> B and B -> A side by side
        start = (ax + ux * 0.2 + off[0], ay + uy * 0.2 + off[1])
        self._log(f"{L.LINKS}/{part}", rr.Arrows2D(
            origins=[start], vectors=[(dx - 2 * 0.2 * ux, dy - 2 * 0.2 * uy)],
            radii=0.004 + 0.006 * float(np.log10(1 + total)),
            colors=[(*colour, 90 if control else 255)],
            labels=[_kb(total)], show_labels=not control), t_ns, stage)
        self._stage_bytes[stage] += nbytes
        top = max(self._stage_bytes)
        self._log(L.BY_STAGE, rr.BarChart(
            np.array([self._stage_bytes.get(s, 0) for s in range(top + 1)], dtype=np.float64),
            color=(120, 160, 220)), t_ns, stage)

    @_guarded
    def totals(self, markdown: str, t_ns: int | None = None, stage: int = 0) -> None:
        self._log(L.TOTALS, self.rr.TextDocument(markdown, media_type="text/markdown"),
                  t_ns, stage)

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
        colour = (self.moving_colour(robot) if self.plan is not None and self.plan.mode == "living"
                  else L.robot_colour(self.plan, robot))
        log_pose(self.rec, robot, t_s, x, y, heading, colour)

    @_guarded
    def log_encounter(self, t_s: float, a: str, b: str, xy_a: tuple[float, float],
                      xy_b: tuple[float, float], text: str = "") -> None:
        """Two robots in range of each other at virtual time t_s: a line and an event."""
        log_encounter(self.rec, t_s, a, b, xy_a, xy_b, text)

    @_guarded
    def log_link(self, t_s: float, a: str, b: str, xy_a: tuple[float, float],
                 xy_b: tuple[float, float], carried: int, *, active: bool,
                 first: bool = False) -> None:
        """An encounter at virtual time t_s: a line between the two robots, as wide as the
        bytes it has carried so far and bright while bytes flow now; an event when it starts."""
        log_link(self.rec, t_s, a, b, xy_a, xy_b, carried, active)
        if first:
            log_encounter_event(self.rec, t_s, f"{a} and {b} in range")

    @_guarded
    def end_link(self, t_s: float, a: str, b: str, carried: int) -> None:
        end_link(self.rec, t_s, a, b, f"{a} and {b} out of range after {_kb(carried)}")

    def moving_colour(self, robot: str) -> tuple[int, int, int]:
        """A robot that moves has its track's colour (the campus legend's)."""
        ids = [r.id for r in self.plan.robots] if self.plan is not None else []
        i = ids.index(robot) if robot in ids else len(ids)
        return L.TRACK_COLOURS[i % len(L.TRACK_COLOURS)]

    @_guarded
    def log_series(self, path: str, name: str, t_s: float, value: float,
                   colour: tuple[int, int, int]) -> None:
        """One value of a named series on the virtual_time timeline."""
        self._style(path, name, colour, step=True)
        log_scalar(self.rec, t_s, path, value)

    # ----------------------------------------------------------------- the end
    def close(self, timeout_s: float = 10.0) -> None:
        """Flush and disconnect; a live view that cannot flush warns instead of raising."""
        if self.rec is None:
            return
        with self._lock:
            rec, self.rec = self.rec, None
            try:
                rec.flush(timeout_sec=timeout_s)
                rec.disconnect()
            except Exception as e:  # noqa: BLE001
                if not self.soft:
                    raise
                self.rec = rec
                self.disable(f"the Rerun viewer did not take the data ({e})")
