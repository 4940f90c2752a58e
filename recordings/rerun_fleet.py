"""A living fleet's recording in Rerun, on the `virtual_time` timeline, from the recording alone:
every robot moving on the campus map (its `pose.report`s), each encounter as a link between
the two robots that lights up with the knowledge-transfer bytes it carried (one line in the
encounters log at its end), every robot's accuracy and the bytes it received over virtual
time (its `status.report`s)."""

from __future__ import annotations

from collections import defaultdict

from recordings import rerun_layout as L
from recordings.fleet_file import Envelope
from recordings.rerun_view import FleetView, kb

KT_KINDS = ("program.query", "program.pseudo", "cpm.query", "cpm.reply", "error")


def tick_times(envs: list[tuple[int, Envelope]]) -> dict[int, float]:
    """Tick -> virtual time, from the clock's ticks."""
    return {int(e.body["t"]): float(e.body["t_s"]) for _, e in envs
            if e.kind == "clock.tick" and "t" in e.body and "t_s" in e.body}


def add_living(view: FleetView, envs: list[tuple[int, Envelope]],
               sizes: list[int]) -> dict[str, int]:
    """Log poses, encounters, accuracy and bytes; return counts of what was logged."""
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
        if e.kind in KT_KINDS and L.is_robot(view.plan, e.dst):
            a, b = sorted((e.src, e.dst))
            kt[(a, b, e.stage)] += sizes[i]
    spans: dict[tuple[str, str, int], tuple[int, float, float]] = {}  # -> end tick, s, s
    by_tick: dict[int, dict[str, dict]] = defaultdict(dict)
    for _, e in envs:
        if e.kind != "status.report":
            continue
        t = int(e.body.get("t", -1))
        if t in when:
            by_tick[t][e.src] = e.body
            view.log_series(f"{L.ACCURACY}/{L.path_part(e.src)}", f"{e.src} top-1", when[t],
                            float(e.body["accuracy"]), view.colour(e.src))
            view.log_series(f"{L.RECEIVED}/{L.path_part(e.src)}", e.src, when[t],
                            float(e.body.get("kt_bytes", 0)), view.colour(e.src))
        for rec in e.body.get("encounters", []):
            a, b = sorted((e.src, str(rec["peer"])))
            key = (a, b, int(rec["start_t"]))
            end = (int(rec["end_t"]), float(rec["start_s"]), float(rec["end_s"]))
            spans[key] = min(spans.get(key, end), end)
    for t in sorted(by_tick):  # the fleet's means
        st = by_tick[t]
        view.log_series(f"{L.ACCURACY}/fleet/top1", "fleet mean top-1", when[t],
                        sum(float(b["accuracy"]) for b in st.values()) / len(st), L.WHITE,
                        width=3)
        view.log_series(f"{L.ACCURACY}/fleet/macro", "fleet mean macro", when[t],
                        sum(float(b["macro_accuracy"]) for b in st.values()) / len(st),
                        L.GREY, width=1.5)
    links = 0
    ends = []  # the encounters log, written in time order (rows out of order mislead Rerun)
    for (a, b, start), (end, s0, s1) in sorted(spans.items()):
        carried = 0
        for t in range(start, max(end, start + 1)):
            if t not in when or a not in poses[t] or b not in poses[t]:
                continue
            now = kt.get((a, b, t), 0)
            carried += now
            view.log_link(when[t], a, b, poses[t][a], poses[t][b], carried, active=now > 0)
            links += 1
        ends.append((when.get(end, s1), a, b,
                     f"{a} and {b}: in range {s0:.0f}-{s1:.0f} s, "
                     + (f"{kb(carried)} of knowledge transfer" if carried else "nothing sent"),
                     carried))
    for t_s, a, b, text, carried in sorted(ends):
        view.end_link(t_s, a, b, text, carried=carried)
    return {"poses": sum(len(p) for p in poses.values()), "encounters": len(spans),
            "link_frames": links}
