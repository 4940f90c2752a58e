"""The CCL mode of a fleet run: groups per scenario j, conditions driven, sweep outputs."""

from __future__ import annotations

import dataclasses
import json
import threading
from dataclasses import dataclass, field
from typing import Any

from bus_sim.zenoh_bus import ZenohBus
from fleet.modes.ccl.drive import drive_conditions, record_stage
from fleet.modes.ccl.plan import plan_groups
from fleet.run.context import Group, PlanContext, RunContext
from fleet.scenario.conditions import Condition
from fleet.view.terminal import Row, plain_outcome
from protocol import messages as m
from recordings.fingerprint import fingerprint_id, numeric_fingerprint


class ReferenceLevels:
    """A sweep's reference levels (chance, the supervised upper bound), computed on a thread
    of their own from the start of the run: in a core's idle moments while the robots run,
    not serially after the last group (they depend only on the scenario's world and seed)."""

    def __init__(self, run: RunContext) -> None:
        self._out: dict[str, Any] = {}
        self._thread = threading.Thread(target=self._compute, args=(run,), daemon=True,
                                        name="reference-levels")
        self._thread.start()

    def _compute(self, run: RunContext) -> None:
        from fleet.modes.ccl import report as ccl_report

        try:
            self._out["levels"] = ccl_report.reference_levels(run.sc)
        except BaseException as e:  # noqa: BLE001 - re-raised by result()
            self._out["error"] = e

    def result(self) -> dict[str, float]:
        while self._thread.is_alive():
            self._thread.join(0.2)  # short joins keep Ctrl-C responsive
        if "error" in self._out:
            raise self._out["error"]
        return self._out["levels"]


@dataclass
class CclMode:
    """Every condition of the scenario (or `--only` these), scenario-major."""

    conds: list[Condition]
    levels: ReferenceLevels | None = field(default=None, init=False)

    def groups(self, plan: PlanContext) -> list[Group]:
        return plan_groups(plan, self.conds)

    def prepare(self, run: RunContext) -> None:
        run.state.conditions = [dataclasses.asdict(c) for c in self.conds]
        if run.sc.sweep is not None and not run.replaying:  # a live sweep, not a replay
            self.levels = ReferenceLevels(run)

    def wave(self, run: RunContext) -> int:
        return run.sc.sweep.parallel if run.sc.sweep is not None else 1

    def total_stages(self, groups: list[Group]) -> int:
        return sum(len(g.plan) * len(g.robots) for g in groups)  # stage 0 + one per teacher

    def drive(self, run: RunContext, bus: ZenohBus, group: Group) -> None:
        drive_conditions(run, bus, group)

    def record(self, run: RunContext, robot: str, reply: m.Body) -> None:
        if isinstance(reply, m.StageReport):
            record_stage(run.state, run.progress, reply, None)

    def check(self, run: RunContext) -> None:
        pass

    def outputs(self, run: RunContext) -> None:
        # A replay re-sends recorded requests without conditions: no sweep rows to report.
        if run.sc.sweep is not None and any("strategy" in r for r in run.state.stages):
            sweep_outputs(run, self.levels)

    def table_rows(self, run: RunContext, results: dict[str, Any]) -> list[Row]:
        return stage_table(results)

    def sections(self, run: RunContext) -> dict[str, Any]:
        return {"seeds": [run.sc.seed]}  # the seeds of the run's conditions

    def report(self, run: RunContext) -> None:
        pass


def stage_table(results: dict[str, Any]) -> list[Row]:
    """The terminal's rows: one per stage (a sweep: per condition, after its last teacher),
    its outcome naming what failed and the fault the scenario injected there."""
    rows = list(results["stages"])
    sweep = any("strategy" in r for r in rows) and len(rows) > 4
    if sweep:
        last = max(int(r["stage"]) for r in rows)
        rows = [r for r in rows if r["stage"] == last]
    students = {r.get("student") for r in rows}
    faults: dict[int, list[str]] = {}
    for f in results.get("faults") or []:
        if f.get("stage") is not None:
            who = f" {f['robot']}" if f.get("robot") else ""
            faults.setdefault(int(f["stage"]), []).append(f"{f['kind']}{who}")
    out: list[Row] = []
    for r in rows:
        row: Row = {}
        if sweep:
            row.update({"strategy": r["strategy"], "n": r["n"], "scenario j": r["scenario"]})
        if len(students) > 1:
            row["student"] = r.get("student")
        row.update({"stage": r["stage"], "teacher met": r["teacher"] or "- (supervised)",
                    "top-1 acc.": r["accuracy"], "macro acc.": r["macro_accuracy"],
                    "pseudo-samples received": r["pseudo_samples"],
                    "payload bytes": r["bytes"], "message bytes": r["message_bytes"]})
        if faults and not sweep:
            row["fault injected"] = ", ".join(faults.get(int(r["stage"]), []))
        row["outcome"] = plain_outcome(r.get("outcome"))
        out.append(row)
    return out


def sweep_outputs(run: RunContext, background: ReferenceLevels | None = None) -> None:
    """results.csv always; the Fig. C plot, reference levels and claims summary."""
    from fleet.modes.ccl import report as ccl_report

    sc, out, con = run.sc, run.out_dir, run.progress.console
    rows = [{**r, "seed": sc.seed} for r in run.state.stages if "strategy" in r]
    ccl_report.write_csv(rows, out / "results.csv",
                         fingerprint=fingerprint_id(numeric_fingerprint()))
    con.print("chance level and the supervised upper bound ...")
    levels = background.result() if background is not None else ccl_report.reference_levels(sc)
    (out / "levels.json").write_text(json.dumps(levels, indent=1))
    assert sc.sweep is not None
    if sc.sweep.p_encs:
        ccl_report.write_encoding_summary(rows, levels, out / "summary.md", command=run.command)
        con.print(f"wrote results.csv, summary.md in {out}")
    elif sc.sweep.budgets_bytes:
        ccl_report.plot_budget(rows, levels, out / "budget.png")
        ccl_report.write_budget_summary(rows, levels, out / "summary.md", command=run.command)
        con.print(f"wrote results.csv, budget.png, summary.md in {out}")
    else:
        ccl_report.plot_fig_c(rows, levels, out / "fig_c.png")
        ccl_report.write_summary(rows, levels, out / "summary.md", command=run.command)
        con.print(f"wrote results.csv, fig_c.png, summary.md in {out}")
