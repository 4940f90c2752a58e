"""A living fleet's recording in Rerun, on the `virtual_time` timeline, from the recording alone:
every robot moving on the campus map (its `pose.report`s), each encounter as a link between
the two robots that lights up with the knowledge-transfer bytes it carried, and every robot's
accuracy over virtual time (its `status.report`s)."""

from __future__ import annotations

from collections import defaultdict

from recordings import rerun_layout as L
from recordings.fleet_file import Envelope
from recordings.rerun_view import FleetView

KT_KINDS = ("program.query", "program.pseudo", "cpm.query", "cpm.reply", "error")
FLEET_KT = f"{L.KT}/fleet"  # the fleet's cumulative knowledge-transfer bytes, virtual time
WHITE, GREY = (235, 235, 235), (150, 150, 150)


def tick_times(envs: list[tuple[int, Envelope]]) -> dict[int, float]:
    """Tick -> virtual time, from the clock's ticks."""
    return {int(e.body["t"]): float(e.body["t_s"]) for _, e in envs
            if e.kind == "clock.tick" and "t" in e.body and "t_s" in e.body}


def add_living(view: FleetView, envs: list[tuple[int, Envelope]],
               sizes: list[int]) -> dict[str, int]:
    """Log poses, encounters and accuracy; return counts of what was logged."""
    when = tick_times(envs)
    poses: dict[int, dict[str, tuple[float, float]]] = defaultdict(dict)
    for _, e in envs:
        if e.kind == "pose.report" and int(e.body.get("t", -1)) in when:
            b = e.body
            t = int(b["t"])
            poses[t][e.src] = (float(b["x"]), float(b["y"]))
            view.log_pose(e.src, when[t], float(b["x"]), float(b["y"]), float(b["heading"]))
    kt: dict[tuple[str, str, int], int] = defaultdict(int)  # (a, b, tick) -> bytes
    for i, e in envs:
        if e.kind in KT_KINDS and e.dst not in ("everyone",):
            a, b = sorted((e.src, e.dst))
            kt[(a, b, e.stage)] += sizes[i]
    spans: dict[tuple[str, str, int], int] = {}  # (a, b, start tick) -> end tick
    by_tick: dict[int, dict[str, dict]] = defaultdict(dict)
    for _, e in envs:
        if e.kind != "status.report":
            continue
        t = int(e.body.get("t", -1))
        if t in when:
            by_tick[t][e.src] = e.body
            view.log_series(f"{L.ACCURACY}/{L.path_part(e.src)}", f"{e.src} top-1", when[t],
                            float(e.body["accuracy"]), view.moving_colour(e.src))
        for rec in e.body.get("encounters", []):
            a, b = sorted((e.src, str(rec["peer"])))
            key = (a, b, int(rec["start_t"]))
            spans[key] = min(spans.get(key, int(rec["end_t"])), int(rec["end_t"]))
    kt_of: dict[str, int] = {}
    for t in sorted(by_tick):  # fleet means and the fleet's cumulative bytes
        st = by_tick[t]
        for r, b in st.items():
            kt_of[r] = int(b.get("kt_bytes", 0))
        view.log_series(f"{L.ACCURACY}/fleet/top1", "fleet mean top-1", when[t],
                        sum(float(b["accuracy"]) for b in st.values()) / len(st), WHITE)
        view.log_series(f"{L.ACCURACY}/fleet/macro", "fleet mean macro", when[t],
                        sum(float(b["macro_accuracy"]) for b in st.values()) / len(st), GREY)
        view.log_series(FLEET_KT, "all robots", when[t], float(sum(kt_of.values())), WHITE)
    links = 0
    for (a, b, start), end in sorted(spans.items()):
        carried = 0
        for t in range(start, max(end, start + 1)):
            if t not in when or a not in poses[t] or b not in poses[t]:
                continue
            now = kt.get((a, b, t), 0)
            carried += now
            view.log_link(when[t], a, b, poses[t][a], poses[t][b], carried, active=now > 0,
                          first=t == start)
            links += 1
        if end in when:
            view.end_link(when[end], a, b, carried)
    return {"poses": sum(len(p) for p in poses.values()), "encounters": len(spans),
            "link_frames": links}
