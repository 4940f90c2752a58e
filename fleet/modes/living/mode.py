"""The living-fleet mode of a fleet run (`mode = "living"`): one group of peer robots driven
by the world clock; results.json's `fleet` section (timeline, encounters, exchanges, memory)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from bus_sim.zenoh_bus import ZenohBus
from fleet.deploy import zygote
from fleet.modes.living import discovery
from fleet.modes.living.clock import Clock
from fleet.modes.living.drive import drive
from fleet.modes.living.memory import PssSampler
from fleet.modes.living.plan import LivingPlan, plan_group
from fleet.modes.living.references import references
from fleet.modes.living.report import Book
from fleet.run.context import Group, PlanContext, RunContext
from fleet.view.terminal import Row
from protocol import live as lv
from protocol import messages as m


@dataclass
class LivingMode:
    plan: LivingPlan | None = None
    clock: Clock | None = None
    sampler: PssSampler | None = None
    started: float = field(default_factory=time.monotonic)
    ready_s: float = 0.0
    memory: dict[str, Any] = field(default_factory=dict)
    read_back: dict[int, dict[str, lv.StatusReport]] = field(default_factory=dict)
    refs: dict[str, Any] | None = None  # floor and ceilings, trained once per run

    def groups(self, plan: PlanContext) -> list[Group]:
        self.started = time.monotonic()
        group = plan_group(plan)
        self.plan = group.plan
        return [group]

    def prepare(self, run: RunContext) -> None:
        sc = run.sc
        if sc.living.zygote:
            assert self.plan is not None
            dates = sorted({c.session for c in self.plan.configs.values()})
            zygote.serve(run.run_id, sc.world.model_dump(mode="json"), sc.seed, dates,
                         run.robots_dir / "zygote.log", strategy=sc.living.strategy)
        self.sampler = PssSampler(lambda: self._pids(run)).start()

    def _pids(self, run: RunContext) -> dict[str, int]:
        pids = {"supervisor": os.getpid()}
        z = zygote.pid_of(run.run_id)
        if z is not None:
            pids["zygote"] = z
        for p in list(run.state.robots):
            if p.exit_code() is None:
                pids[p.id] = p.pid
        return pids

    def wave(self, run: RunContext) -> int:
        return 1

    def total_stages(self, groups: list[Group]) -> int:
        return groups[0].plan.ticks  # the bar counts clock ticks

    def drive(self, run: RunContext, bus: ZenohBus, group: Group) -> None:
        drive(run, bus, group, self)

    def record(self, run: RunContext, robot: str, reply: m.Body) -> None:
        """A live run's clock files the robots' status publications itself; `fleet merge` of
        a run whose supervisor died hands them here, read back from the robots' logs."""
        if isinstance(reply, lv.StatusReport):
            self.read_back.setdefault(reply.t, {})[robot] = reply

    def check(self, run: RunContext) -> None:
        pass

    def outputs(self, run: RunContext) -> None:
        from fleet.modes.living.plots import run_plots

        run_plots(run.out_dir / "results.json", run.out_dir)

    def table_rows(self, run: RunContext, results: dict[str, Any]) -> list[Row]:
        """One row per robot: accuracy and classes known at its first and last report, the
        encounters it had and the exchanges it asked for, the knowledge-transfer bytes it
        received, and whether it lasted to the end (else when it left and why)."""
        f = results.get("living", {})
        last_tick = int(f.get("ticks") or run.sc.living.ticks) - 1
        exits = {r["id"]: r.get("exit_code") for r in results.get("robots", [])}
        faults = {x.get("robot"): x for x in results.get("faults") or [] if x.get("robot")}
        met: dict[str, int] = {}
        for e in f.get("encounters", []):
            for r in e["robots"]:
                met[r] = met.get(r, 0) + 1
        asked: dict[str, list[str]] = {}
        for e in f.get("exchanges", []):
            asked.setdefault(e["student"], []).append(e["outcome"])
        rows: list[Row] = []
        for r in f.get("robots", []):
            outcomes = asked.get(r["id"], [])
            outcome = "ok"
            if r["last_t"] < last_tick:
                fault = faults.get(r["id"])
                why = (f"{fault['kind']} fault" if fault else
                       f"exit code {exits.get(r['id'])}")
                outcome = f"left at tick {r['last_t']} ({why})"
            elif exits.get(r["id"]) not in (0, None):
                outcome = f"exit code {exits[r['id']]}"
            rows.append({"robot": r["id"], "ticks": f"{r['first_t']}-{r['last_t']}",
                         "top-1 first": r["top1_start"], "top-1 last": r["top1_end"],
                         "macro last": r["macro_end"],
                         "classes known": f"{r['classes_start']} -> {r['classes_end']}",
                         "encounters": met.get(r["id"], 0),
                         "exchanges learned/asked":
                             f"{outcomes.count('learned')}/{len(outcomes)}",
                         "KT bytes received": r["kt_bytes"], "outcome": outcome})
        return rows

    def sections(self, run: RunContext) -> dict[str, Any]:
        if self.sampler is not None and not self.memory:
            self.memory = self.sampler.stop()
        f = run.sc.living
        out: dict[str, Any] = {
            "policy": f.policy, "strategy": f.strategy, "n": f.n, "robots_planned": f.robots,
            "range_m": f.range_m, "tick_s": f.tick_s, "duration_s": f.duration_s,
            "ticks": f.ticks, "hidden": run.sc.learning.hidden, "zygote": f.zygote,
            "learner": f.learner, "memory_per_class": f.memory_per_class, "anchor": f.anchor,
            "provenance": f.provenance, "reask_s": f.reask_s, "memory": self.memory}
        # What discovery cost (poses per robot per tick, neighbourhood, wall split): from
        # the robots' ledgers (fleet.modes.living.discovery).
        found, unreadable = discovery.read(run.robots_dir)
        if found or unreadable:
            out["discovery"] = {**discovery.summarize(found), "unreadable": unreadable}
        c = self.clock
        if c is None and self.read_back:  # `fleet merge`: the book again, from the logs
            book = Book(f.tick_s)
            for t in sorted(self.read_back):
                statuses = self.read_back[t]
                book.tick(t, t * f.tick_s, statuses, sorted(statuses))
            out.update(book.section())
            out["rebuilt_from_logs"] = True  # the roster per tick: the robots that reported
        if c is not None:
            out.update(c.book.section())
            out["wall"] = {"startup_s": round(self.ready_s, 2),
                           "simulation_s": round(c.wall_s, 2),
                           "per_virtual_hour_s": round(c.wall_s * 3600 / f.duration_s, 1)
                           if c.wall_s else None,
                           "load_average": list(os.getloadavg())}
        if out.get("robots") and self.plan is not None:
            if self.refs is None:
                self.refs = references(self.plan.configs, out)
            out["references"] = self.refs
        return {"living": out}

    def report(self, run: RunContext) -> None:
        c, con = self.clock, run.progress.console
        mem = self.memory
        if mem:
            con.print(f"memory: peak total PSS {mem['peak_total_pss_mb']:.0f} MB over "
                      f"{mem['peak_processes']} processes (robots median "
                      f"{mem['robot_pss_mb_at_peak']['median']:.0f} MB)")
        if c is None or not c.book.timeline:
            return
        first, last = c.book.timeline.first(), c.book.timeline.last()
        n = c.book.section()["counts"]
        con.print(f"living fleet ({run.sc.living.policy}, {run.sc.living.strategy}): "
                  f"{n['encounters']} encounters, {n['exchanges']} exchanges ("
                  + ", ".join(f"{k} {v}" for k, v in n["exchange_outcomes"].items())
                  + f"); fleet top-1 {first['top1_mean']:.3f} -> "
                  f"{last['top1_mean']:.3f} ± {last['top1_sd']:.3f}, "
                  f"{last['kt_bytes']:,} KT bytes; simulated {run.sc.living.duration_s:g} s "
                  f"in {c.wall_s:.1f} s")
        r = self.refs
        if r:
            con.print(f"references: floor {r['floor_top1']:.3f}, contact ceiling "
                      f"{r['contact_top1_mean']:.3f}, pooled ceiling {r['pooled_top1']:.3f}; "
                      f"the fleet ends at {r['fractions']['of_pooled']:.0%} of pooled, "
                      f"{r['fractions']['of_contact']:.0%} of contact, "
                      f"{r['peak_to_end_drop']:.3f} below its peak")

