"""Rerun views of a fleet: robots and messages as a graph, bytes per link, accuracy, the campus."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import msgpack
import numpy as np

if TYPE_CHECKING:
    import rerun as rr

    from bus_sim.world import World

APP_ID = "ccl-fleet"
ROLE_COLOURS = {"supervisor": (160, 160, 160), "student": (66, 135, 245),
                "teacher": (245, 158, 66), "dsi": (80, 200, 120), "aggregator": (200, 80, 160)}
SESSION_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
                   (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127)]


def _rr():
    try:
        import rerun
    except ImportError as e:  # the Rerun SDK is an optional extra
        raise RuntimeError("Rerun views need the rerun-sdk: pip install -e '.[rerun]'") from e
    return rerun


def role_of(robot: str) -> str:
    return next((r for r in ROLE_COLOURS if robot.startswith(r)), "teacher")


class FleetView:
    """Writes fleet events to one Rerun recording (a file sink or a spawned viewer)."""

    def __init__(self, run_id: str, *, save: str | Path | None = None,
                 spawn: bool = False) -> None:
        rr = _rr()
        self.rr = rr
        self.rec: rr.RecordingStream = rr.RecordingStream(APP_ID, recording_id=run_id)
        if save is not None:
            self.rec.save(str(save))
        elif spawn:
            self.rec.spawn()
        self._robots: list[str] = []
        self._edges: set[tuple[str, str]] = set()
        self._bytes: dict[str, int] = defaultdict(int)

    def _at(self, t_ns: int | None = None, stage: int | None = None) -> None:
        if t_ns is not None:
            self.rec.set_time("bus_time", timestamp=np.datetime64(int(t_ns), "ns"))
        if stage is not None:
            self.rec.set_time("stage", sequence=int(stage))

    def robot(self, robot: str, t_ns: int | None = None) -> None:
        """A robot joined: a node of the fleet graph."""
        if robot in self._robots:
            return
        self._robots.append(robot)
        self._at(t_ns)
        self.rec.log("fleet/graph", self.rr.GraphNodes(
            node_ids=self._robots, labels=self._robots,
            colors=[ROLE_COLOURS[role_of(r)] for r in self._robots]))
        self.event(f"{robot} joined", t_ns)

    def message(self, t_ns: int, src: str, dst: str, kind: str, nbytes: int,
                stage: int) -> None:
        """One message: an edge of the graph, and the link's cumulative bytes."""
        for r in (src, dst):
            self.robot(r, t_ns)
        self._at(t_ns, stage)
        if (src, dst) not in self._edges:
            self._edges.add((src, dst))
            self.rec.log("fleet/graph", self.rr.GraphEdges(sorted(self._edges),
                                                            graph_type="directed"))
        link = f"{src}->{dst}"
        self._bytes[link] += nbytes
        self.rec.log(f"traffic/bytes/{src}/{dst}", self.rr.Scalars(float(self._bytes[link])))
        self.rec.log(f"traffic/message_bytes/{src}/{dst}", self.rr.Scalars(float(nbytes)))
        self.rec.log("traffic/log", self.rr.TextLog(f"{src} -> {dst}: {kind} ({nbytes} B)",
                                                    level="DEBUG"))

    def stage(self, stage: int, accuracy: float, macro: float, t_ns: int | None = None) -> None:
        self._at(t_ns, stage)
        self.rec.log("accuracy/top1", self.rr.Scalars(float(accuracy)))
        self.rec.log("accuracy/macro", self.rr.Scalars(float(macro)))
        self.event(f"stage {stage}: accuracy {accuracy:.3f}, macro {macro:.3f}", t_ns)

    def event(self, text: str, t_ns: int | None = None, level: str = "INFO") -> None:
        self._at(t_ns)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def campus(self, world: World, sessions: dict[str, str]) -> None:
        """Static map: class cells of the grid and each robot's trajectory (north up)."""
        g = world.grid
        dx, dy = (g.x1 - g.x0) / g.size, (g.y1 - g.y0) / g.size
        centres = g.cell_centres()
        used = g.cell_to_class >= 0
        # Map frame: east to the right, north up (Rerun's 2-D y axis points down).
        self.rec.log("campus/cells", self.rr.Boxes2D(
            centers=np.c_[centres[used, 1], -centres[used, 0]],
            sizes=np.tile([dy, dx], (int(used.sum()), 1)),
            labels=[str(c) for c in g.cell_to_class[used]], colors=(200, 200, 200, 60)),
            static=True)
        for i, (robot, date) in enumerate(sorted(sessions.items())):
            s = world.session(date)
            self.rec.log(f"campus/trajectories/{robot}", self.rr.LineStrips2D(
                [np.c_[s.y, -s.x]], labels=[f"{robot} {date}"],
                colors=[SESSION_COLOURS[i % len(SESSION_COLOURS)]]), static=True)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def add_recording(view: FleetView, mcap_path: str | Path, *, with_campus: bool = True,
                  stages: bool = True) -> dict[str, int]:
    """Log a fleet.mcap's traffic (and its campus) into a view; return what was logged."""
    from recordings.replay import load

    rec = load(mcap_path)
    if with_campus:
        _campus_from_scenario(view, rec.scenario_text)
    n_stages = 0
    for m in rec.messages:
        _, kind, _, src, dst, _, stage, _, body = msgpack.unpackb(m.data, strict_map_key=False)
        view.message(m.log_time, src, dst, kind, len(m.data), stage)
        if stages and kind == "control.stage_report":
            view.stage(body["stage"], body["accuracy"], body["macro_accuracy"], m.log_time)
            n_stages += 1
    return {"messages": len(rec.messages), "robots": len(view._robots), "stages": n_stages}


def mcap_to_rrd(mcap_path: str | Path, rrd_path: str | Path, *,
                with_campus: bool = True) -> dict[str, int]:
    """Convert a fleet.mcap into a Rerun file; return what was written."""
    from recordings.replay import load

    view = FleetView(load(mcap_path).run_id, save=rrd_path)
    try:
        return add_recording(view, mcap_path, with_campus=with_campus)
    finally:
        view.close()


def _campus_from_scenario(view: FleetView, scenario_text: str) -> None:
    from bus_sim.world import World
    from fleet.ccl.plan import plan_sessions
    from fleet.scenario import parse

    sc = parse(scenario_text)
    world = World(sc.world, seed=sc.seed)
    view.campus(world, plan_sessions(sc, world))
