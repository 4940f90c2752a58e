"""Driving a CCL group: stage 0, then one encounter per teacher, for every condition."""

from __future__ import annotations

import msgspec

from bus_sim.zenoh_bus import ZenohBus
from fleet.modes.ccl.faults import FaultInjector
from fleet.modes.ccl.plan import student, teachers
from fleet.run.context import Group, RunContext, RunFailed, RunState
from fleet.scenario import Fault, Scenario
from fleet.scenario.conditions import Condition
from fleet.view.terminal import Progress
from protocol import keys
from protocol import messages as m


def drive_conditions(run: RunContext, bus: ZenohBus, group: Group) -> None:
    """For each condition: stage 0, then one encounter per teacher; then shut down.

    Faults of the scenario are injected into the first condition (docs/reliability.md).
    """
    sc = run.sc
    injector = FaultInjector(sc, group, run.state)
    met = teachers(group)
    for ci, cond in enumerate(group.plan):
        for stage in range(len(met) + 1):
            bus.stage = stage
            faults = injector.for_stage(stage) if ci == 0 and stage else []
            body = stage_request(sc, cond, stage, met, faults)
            run.progress.stage_started(stage, met[stage - 1] if stage else None)
            injector.inject(faults, stage)
            report = run.request(bus, student(group), keys.CONTROL, body, sc.timeouts.stage_s)
            if not isinstance(report, m.StageReport):
                raise RunFailed(f"{student(group)} answered {type(report).__name__} "
                                "to a stage request")
            row = record_stage(run.state, run.progress, report, cond, student=student(group))
            injector.settle(row)
    injector.resume_all()
    bus.stage = len(met) + 1
    run.shutdown(bus, group)


def stage_request(sc: Scenario, cond: Condition, stage: int, met: list[str],
                  faults: list[Fault]) -> m.Body:
    """Stage 0: evaluate the supervised student; stage s: meet teacher s over its link."""
    if stage == 0:
        return m.Evaluate(stage=0, strategy=cond.strategy)
    link, budget = stage_link(sc, stage, faults, cond)
    return m.Encounter(teacher=met[stage - 1], stage=stage, strategy=cond.strategy, n=cond.n,
                       p_enc=cond.p_enc or sc.ccl.p_enc, x_dense=sc.ccl.x_dense, p_k=sc.ccl.p_k,
                       link=link, budget_aware=budget,
                       duplicate=any(f.kind == "duplicate" for f in faults))


def stage_link(sc: Scenario, stage: int, faults: list[Fault],
               cond: Condition | None = None) -> tuple[m.Link | None, bool]:
    """The encounter's link: the condition's budget, else the scenario's per-stage override
    or default link; then faults."""
    if cond is not None and cond.budget and sc.sweep is not None:
        w = sc.sweep.budget_window_s
        return m.Link(bandwidth_bps=cond.budget * 8 / w, window_s=w, seed=stage), True
    base = next((e for e in sc.encounters if e.stage == stage), None) or sc.link
    if base is None and not any(f.kind in ("partition", "drop") for f in faults):
        return None, False
    fields = base.model_dump(exclude={"stage", "budget_aware"}) if base is not None else {}
    link = m.Link(**fields, seed=stage)
    for f in faults:
        if f.kind == "partition":  # out of range for the whole encounter
            link = msgspec.structs.replace(link, window_s=1e-9)
        elif f.kind == "drop":
            link = msgspec.structs.replace(link, loss=f.loss)
    return link, bool(base is not None and base.budget_aware)


def record_stage(state: RunState, progress: Progress, report: m.StageReport,
                 cond: Condition | None, student: str = "") -> dict[str, object]:
    """One row of results.json's `stages` (and of results.csv in a sweep)."""
    row: dict[str, object] = {"student": student}
    if cond is not None:
        row.update(strategy=cond.strategy, n=cond.n, scenario=cond.scenario,
                   budget=cond.budget, p_enc=cond.p_enc)
    row.update(stage=report.stage, teacher=report.teacher, accuracy=report.accuracy,
               macro_accuracy=report.macro_accuracy, retention=report.retention,
               pseudo_samples=report.pseudo_samples,
               bytes=report.payload_bytes, message_bytes=report.message_bytes,
               query_bytes=report.query_bytes, self_samples=report.self_samples,
               teacher_queries=report.teacher_queries, outcome=report.outcome,
               n_used=report.n_used, p_enc_used=report.p_enc_used, link=dict(report.link),
               known_classes=list(report.known_classes))
    with state.lock:
        state.stages.append(row)
        if report.outcome.startswith(m.PROGRAM_REFUSALS):  # the run fails, the teacher named
            state.failures.append({"robot": report.teacher, "stage": report.stage,
                                   "error": report.outcome})
    progress.stage_done(row)
    return row
