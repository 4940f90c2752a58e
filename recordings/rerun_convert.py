"""A fleet.mcap as a Rerun recording: the designed view, built from the recording alone."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from recordings import fleet_meta
from recordings import rerun_layout as L
from recordings.fleet_file import Envelope, FleetFile, open_recording, unpack
from recordings.report import report
from recordings.rerun_fleet import KT_KINDS, add_living, tick_times
from recordings.rerun_view import FleetView, kb

OLD_RECORDING = ("older recording: no plan/campus metadata records; robots and stages are "
                 "inferred from the messages, no campus panel")


def _condition(body: dict) -> str:
    return f"{body.get('strategy', '')} n={body.get('n', '')}"


def _conditions(envs: list[tuple[int, Envelope]]) -> dict[int, str]:
    """Message index of each stage report -> its condition (strategy and N), when the run has
    more than one; stage-0 reports take the condition of the student's next encounter."""
    asked = [(i, e.dst, _condition(e.body)) for i, e in envs if e.kind == "control.encounter"]
    if len({c for _, _, c in asked}) <= 1:
        return {}
    out = {}
    for i, e in envs:
        if e.kind != "control.stage_report":
            continue
        mine = [(j, c) for j, dst, c in asked if dst == e.src]
        before = [c for j, c in mine if j < i]
        after = [c for j, c in mine if j > i]
        pick = after[0] if e.body.get("stage") == 0 and after else (before or after or [""])[-1]
        out[i] = pick
    return out


def _macro(correct: dict, total: dict) -> float:
    return sum(correct.get(c, 0) / n for c, n in total.items() if n) / len(total) if total else 0.0


def add_events(view: FleetView, envs: list[tuple[int, Envelope]]) -> int:
    """Stage meetings, stage reports (accuracy), DSI sessions; return the reports logged."""
    conds = _conditions(envs)
    n = 0
    for i, e in envs:
        b = e.body
        if e.kind == "control.evaluate":
            view.event(f"stage 0: {e.dst}: supervised training"
                       + (f" ({b.get('strategy')})" if b.get("strategy") else ""),
                       t_ns=e.t, stage=e.stage)
        elif e.kind == "control.encounter":
            view.event(f"stage {e.stage}: {e.dst} meets {b.get('teacher')} "
                       f"({_condition(b)})", t_ns=e.t, stage=e.stage)
        elif e.kind == "control.stage_report":
            view.stage_report(int(b["stage"]), e.src, float(b["accuracy"]),
                              float(b["macro_accuracy"]), t_ns=e.t, condition=conds.get(i, ""),
                              detail=f"{b.get('pseudo_samples', 0)} pseudo-samples"
                                     + ("" if b.get("outcome", "ok") == "ok" else ", failed"))
            n += 1
        elif e.kind == "control.dsi_session":
            view.event(f"stage {e.stage}: session {b.get('session')} ({b.get('date')}) -> "
                       f"{e.dst}", t_ns=e.t, stage=e.stage)
        elif e.kind == "control.dsi_session_report":
            sent = (f"sent {b.get('encoding')} statistics, {b.get('message_bytes')} B"
                    if b.get("message_bytes") else "kept its statistics for its peers")
            view.event(f"stage {e.stage}: {e.src} admitted {b.get('admitted')} samples, {sent}",
                       t_ns=e.t, stage=e.stage)
            if int(b.get("total_count", -1)) >= 0:
                view.samples(int(b["total_count"]), t_ns=e.t, stage=e.stage)
        elif e.kind == "control.dsi_eval_report":
            view.stage_report(e.stage, e.src, float(b["accuracy"]),
                              _macro(b.get("class_correct", {}), b.get("class_total", {})),
                              t_ns=e.t, detail=f"W of {b.get('count')} samples")
            n += 1
    return n


def _teacher_of(envs: list[tuple[int, Envelope]], i: int, student: str) -> str:
    """The teacher the student met in the encounter a stage report closes."""
    met = [e.body.get("teacher", "") for j, e in envs
           if j < i and e.kind == "control.encounter" and e.dst == student]
    return str(met[-1]) if met else ""


def _why(outcome: str) -> str:
    """An outcome in plain words: `BusUnavailable: unavailable: no reply from
    fleet/<run>/teacher2/program within 5 s` -> `no reply from teacher2/program within 5 s
    (BusUnavailable)`."""
    text = re.sub(r"fleet/[^/\s]+/", "", outcome)
    m = re.match(r"^([A-Z]\w+): (?:\w+: )?(.*)$", text)
    return f"{m.group(2)} ({m.group(1)})" if m else text


def add_failures(view: FleetView, envs: list[tuple[int, Envelope]],
                 gaps: dict | None = None) -> int:
    """What failed, as ERROR/WARN events naming the robot, marked on the graph and on the
    accuracy plot: failed encounters (a stage report's outcome), error answers, living-fleet
    exchanges that did not end in learning, robots whose logs ended early."""
    n = 0
    for i, e in envs:
        b = e.body
        if e.kind == "control.stage_report" and str(b.get("outcome", "ok")) != "ok":
            teacher = _teacher_of(envs, i, e.src) if int(b.get("stage", 0)) else ""
            who = f"{e.src} meets {teacher}" if teacher else f"{e.src}"
            why = _why(str(b["outcome"]))
            view.failure(teacher or e.src, f"FAILED stage {b.get('stage')}, {who}: {why}",
                         mark=f"stage {b.get('stage')}",
                         t_ns=e.t, stage=e.stage, accuracy=float(b["accuracy"]))
            n += 1
        elif e.kind == "error":
            view.failure(e.src, f"stage {e.stage}: {e.src} answered {e.dst} with error "
                                f"{b.get('code')}: {_why(str(b.get('detail', '')))[:200]}",
                         t_ns=e.t, stage=e.stage, level="WARN")
            n += 1
        elif e.kind == "status.report":
            for x in b.get("exchanges", []):
                if x.get("outcome") != "learned":
                    view.failure(str(x.get("teacher")),
                                 f"{e.src} asked {x.get('teacher')} for pseudo-samples: "
                                 f"{x.get('outcome')} ({kb(int(x.get('bytes', 0)))} spent)",
                                 t_ns=e.t, stage=e.stage, level="WARN")
                    n += 1
    t_end = max((e.t for _, e in envs), default=0)
    last = max((e.stage for _, e in envs), default=0)
    for robot in sorted(gaps or {}):
        view.failure(robot, f"{robot}'s log ended early (its process was killed or crashed): "
                            "messages it sent last may be missing", t_ns=t_end, stage=last,
                     level="WARN")
        n += 1
    return n


def add_traffic(view: FleetView, envs: list[tuple[int, Envelope]], sizes: list[int]) -> None:
    """Every message, stage by stage (the plots' x axis): a message sent late with an early
    stage counts towards that stage."""
    for i, e in sorted(envs, key=lambda ie: (ie[1].stage, ie[1].t, ie[0])):
        view.message(e.t, e.src, e.dst, e.kind, sizes[i], e.stage, e.seq)


def _living(plan: fleet_meta.Plan | None) -> bool:
    return plan is not None and plan.mode == "living"


def totals_markdown(rep: dict) -> str:
    """`fleet report`'s totals as markdown tables."""
    def table(title: str, rows: dict) -> str:
        lines = [f"**{title}**", "", "| | messages | bytes | pseudo-samples |", "|---|--:|--:|--:|"]
        lines += [f"| {k} | {r['messages']} | {r['bytes']:,} | {r['pseudo_samples']} |"
                  for k, r in rows.items()]
        return "\n".join(lines)

    head = (f"**{rep['total_messages']} messages, {rep['total_bytes']:,} bytes, "
            f"{rep['total_pseudo_samples']} pseudo-samples**")
    return "\n\n".join([head, table("per stage", rep["by_stage"]),
                        table("per kind", rep["by_kind"]), table("per link", rep["by_link"])])


def envelopes(rec: FleetFile) -> tuple[list[tuple[int, Envelope]], list[int]]:
    """Decodable envelopes in send-time order (with their index) and every message's size."""
    envs = [(i, e) for i, m in enumerate(rec.messages) if (e := unpack(m.data)) is not None]
    envs.sort(key=lambda ie: (ie[1].t, ie[0]))
    return envs, [len(m.data) for m in rec.messages]


def recording_mode(rec: FleetFile, plan: fleet_meta.Plan | None) -> str:
    """ccl, sweep, dsi or living: the plan's mode, a sweep when its scenario has one."""
    if plan is not None and plan.mode in ("dsi", "living"):
        return plan.mode
    if plan is None and any(m.topic.endswith("/stats") for m in rec.messages):
        return "dsi"
    try:
        scenario = tomllib.loads(str(rec.metadata.get("fleet", {}).get("scenario", "")))
    except tomllib.TOMLDecodeError:
        scenario = {}
    return "sweep" if "sweep" in scenario else "ccl"


def span_of(envs: list[tuple[int, Envelope]]) -> L.Span:
    """The run's whole range: its last stage, and a living fleet's last virtual time."""
    ticks = tick_times(envs)
    return L.Span(stages=max((e.stage for _, e in envs), default=0),
                  virtual_s=max(ticks.values(), default=0.0))


def add_recording(view: FleetView, path: str | Path, *, live: bool = False) -> dict[str, int]:
    """Log a recording into a view. `live`: only its traffic, failures and totals (the live
    view already showed the plan, the stages and the events as they happened)."""
    rec = open_recording(path)
    envs, sizes = envelopes(rec)
    stats = {"messages": len(rec.messages), "undecodable": len(rec.messages) - len(envs),
             "stages": 0, "robots": 0}
    t_end = max((e.t for _, e in envs), default=0)
    last_stage = max((e.stage for _, e in envs), default=0)
    gaps = rec.metadata.get("gaps", {})
    plan, campus, outcome = fleet_meta.from_records(rec.metadata)
    if (view.plan or plan) is not None and (view.plan or plan).mode == "living":
        view.clock = tick_times(envs)  # every log of a living fleet also at its virtual time
    if live and view.dsi:
        # The live DSI view gets no stage hooks as a run goes (the sessions are reported by
        # the nodes): its sessions and evaluations come from the recording at the end.
        stats["stages"] = add_events(view, envs)
    if not live:
        t0 = min((e.t for _, e in envs), default=0)
        if plan is None:
            plan = fleet_meta.infer_plan([(e.kind, e.src, e.dst, e.stage, e.body)
                                          for _, e in envs])
            view.event(OLD_RECORDING, t_ns=t0, stage=0, level="WARN")
        view.start(plan, campus, t_ns=t0)
        how = "first message (inferred)" if plan.inferred else "in the recorded plan"
        for r in plan.robots:
            view.robot_joined(r.id, t0, 0, how=how)
        stats["stages"] = add_events(view, envs)
    every = envs
    if _living(view.plan):
        stats.update(add_living(view, envs, sizes))
        # Ticks, poses and statuses are in the campus and accuracy views: the traffic views
        # show the knowledge transfer (each of those messages, as for every fleet).
        envs = [(i, e) for i, e in envs if e.kind in KT_KINDS]
    add_traffic(view, envs, sizes)
    stats["failures"] = add_failures(view, every, gaps)
    view.totals(totals_markdown(report(path)), t_ns=t_end, stage=last_stage)
    if not live:
        if outcome is not None:
            view.outcome(outcome.status, outcome.detail, t_ns=t_end + 1, stage=last_stage)
        else:
            acked = {e.src for _, e in envs if e.kind == "ack" and e.stage == last_stage}
            everyone = {r.id for r in plan.robots}
            done = bool(everyone) and everyone <= acked
            view.outcome("ok" if done and not gaps else "incomplete",
                         "every robot acknowledged its shutdown (inferred)" if done else
                         "not every robot acknowledged a shutdown (inferred)",
                         t_ns=t_end + 1, stage=last_stage)
    stats["robots"] = len({r for _, e in envs for r in (e.src, e.dst)
                           if L.is_robot(view.plan, r)})
    return stats


def mcap_to_rrd(mcap_path: str | Path, rrd_path: str | Path) -> dict[str, int]:
    """Convert a fleet.mcap into a Rerun file with its mode's application id and default
    blueprint, its plots fixed to the run's whole range; what was written."""
    rec = open_recording(mcap_path)
    plan, campus, _ = fleet_meta.from_records(rec.metadata)
    envs, _ = envelopes(rec)
    view = FleetView(rec.run_id, mode=recording_mode(rec, plan), save=rrd_path,
                     campus=campus, plan=plan, span=span_of(envs))
    try:
        info = add_recording(view, mcap_path)
    finally:
        view.close()
    info["inferred_plan"] = int(plan is None)
    return info
