"""The DSI mode of a fleet run: one group, sessions driven, W checked exact, the table."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bus_sim.zenoh_bus import ZenohBus
from fleet.modes.dsi.check import exactness, macro_accuracy, summary
from fleet.modes.dsi.drive import drive, record
from fleet.modes.dsi.plan import DsiPlan, plan_group
from fleet.modes.dsi.table import write_table
from fleet.run.context import Group, PlanContext, RunContext, RunFailed
from fleet.view.terminal import Progress, Row
from protocol import messages as m

MODELS = "models.npz"  # [dsi] keep_models: the aggregator's W at every evaluation


@dataclass
class DsiMode:
    """Nodes (and the aggregator) as processes; afterwards the fleet's W against the
    centralised W of one `Statistics` over all the same data pooled (results.json `dsi`)."""

    plan: DsiPlan | None = None
    check_: dict[str, Any] = field(default_factory=dict)
    summary_: dict[str, Any] = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    fleet_seconds: float = 0.0

    def groups(self, plan: PlanContext) -> list[Group]:
        group = plan_group(plan)
        self.plan = group.plan
        return [group]

    def prepare(self, run: RunContext) -> None:
        pass

    def wave(self, run: RunContext) -> int:
        return 1

    def total_stages(self, groups: list[Group]) -> int:
        return len(groups[0].plan.dates)

    def drive(self, run: RunContext, bus: ZenohBus, group: Group) -> None:
        drive(run, bus, group)

    def record(self, run: RunContext, robot: str, reply: m.Body) -> None:
        assert self.plan is not None
        record(self.plan, robot, reply, run.progress)

    def check(self, run: RunContext) -> None:
        self.fleet_seconds = time.perf_counter() - self.started
        assert self.plan is not None
        try:
            self.check_ = exactness(run.sc, self.plan, run.progress)
        except (ValueError, KeyError) as e:  # the fleet's reports do not add up
            raise RunFailed(f"W check failed: {e}") from None
        if not self.check_["w_equal"]:
            raise RunFailed("fleet W differs from the centralised W by "
                            f"{self.check_['w_max_rel_diff']:.3g}")

    def outputs(self, run: RunContext) -> None:
        if self.plan is not None and self.plan.kept:
            write_models(run.out_dir / MODELS, self.plan)
        if run.sc.dsi.table:
            write_table(run.sc, run.out_dir, run.progress)

    def table_rows(self, run: RunContext, results: dict[str, Any]) -> list[Row]:
        """One row per node's last evaluation of the fleet's W (results.json keeps the `dsi`
        section): how many training samples W pools, its accuracy on the node's own test
        frames, what the node fetched to build it, and whether W matched the centralised W."""
        p = self.plan
        if p is None:
            return []
        w = self.check_.get("w_equal")
        verdict = ("ok" if w else "W differs from the centralised W" if w is not None
                   else "W not checked")
        return [{"node": r, "sessions trained": sum(x["node"] == r for x in p.sessions),
                 "samples in W": e["count"], "top-1 acc.": e["accuracy"],
                 "macro acc.": macro_accuracy(e["class_correct"], e["class_total"]),
                 "test frames": e["test_samples"], "fetched bytes": e["fetched_bytes"],
                 "outcome": verdict if results.get("status") == "ok" else
                 str(results.get("status"))} for r, e in p.evals.items()]

    def sections(self, run: RunContext) -> dict[str, Any]:
        """results.json's `dsi` section."""
        if self.plan is None:
            return {}
        seconds = self.fleet_seconds or time.perf_counter() - self.started
        self.summary_ = summary(run.sc, self.plan, self.check_, run.out_dir / "fleet.mcap",
                                seconds)
        return {"dsi": self.summary_}

    def report(self, run: RunContext) -> None:
        if self.summary_:
            print_summary(run.progress, self.summary_)


def write_models(path: Path, p: DsiPlan) -> None:
    """models.npz ([dsi] keep_models): `units` [n] (units done), `count` [n] (samples in W)
    and `W` [n, D, C], the aggregator's W at each evaluation, in order."""
    np.savez_compressed(path, units=np.array([u for u, _, _ in p.kept], np.int64),
                        count=np.array([c for _, c, _ in p.kept], np.int64),
                        W=np.stack([W for _, _, W in p.kept]))


def print_summary(progress: Progress, s: dict[str, Any]) -> None:
    con = progress.console
    kinds: dict[str, list[int]] = {}
    for r in s["messages"]:
        kinds.setdefault(r["kind"], []).append(r["message_bytes"])
    for kind, sizes in sorted(kinds.items()):
        con.print(f"{kind}: {len(sizes)} messages published, {sum(sizes)} B (max {max(sizes)} "
                  f"B; dense arrays {s['dense_bytes']} B, naive D²+DC floats "
                  f"{s['naive_bytes']} B)")
    if "w_equal" not in s:
        con.print("[red]W not checked[/] (the fleet did not finish)")
        return
    verdict = "[green]EQUAL[/]" if s["w_equal"] else "[red]DIFFERENT[/]"
    same = (f"same W on every robot: {s['same_w_everywhere']}" if s["topology"] == "star" else
            "each p2p node checked on its own sum")
    con.print(f"fleet W vs centralised W (D = {s['dim']}, C = {s['classes']}, "
              f"{s['pooled_count']} samples): max relative difference "
              f"{s['w_max_rel_diff']:.3g} (bound {s['w_rtol']:g}), {same} -> {verdict}")
    if s.get("withheld_at_end"):
        con.print(f"{s['withheld_at_end']} of {s['admitted_count']} admitted samples never left "
                  "their node: their class never reached min_class_count in one update (W over "
                  f"all of them differs by {s['w_admitted_rel_diff']:.3g} relative)")
    if len(s["curve"]) > 1:
        con.print("fleet accuracy on the test frames of every session so far: " + ", ".join(
            f"{p['messages']} msgs {p['accuracy']:.3f}" for p in s["curve"]))
    con.print(f"accuracy of the fleet's W on all test frames: {s['fleet_accuracy']:.4f} "
              f"(centralised W: {s['centralised_accuracy']:.4f}); macro "
              f"{s['fleet_macro_accuracy']:.4f}")


