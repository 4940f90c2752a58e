"""The terminal view of a run (rich): robots joining, stages advancing, the results table."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress
from rich.table import Table

if TYPE_CHECKING:
    from agents.config import RobotConfig
    from fleet.scenario import Scenario


class Progress:
    def __init__(self, *, quiet: bool = False) -> None:
        self.console = Console(stderr=True, quiet=quiet)
        self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(),
                                 console=self.console, transient=False)
        self._robots = self._stages = None
        self.view = None  # a recordings.rerun_view.FleetView when --rerun is on
        self._view_setup: threading.Thread | None = None
        self._sweep = False

    def warn(self, text: str) -> None:
        """One warning line (also when --quiet: a warning is not progress)."""
        if self.console.quiet:
            print(text, file=sys.stderr)
        else:
            self.console.print(text, style="yellow", markup=False, highlight=False, soft_wrap=True)

    def plan(self, sc: Scenario, cfgs: Iterable[RobotConfig]) -> None:
        """The live view gets the plan and the campus (built on a thread: robots start
        meanwhile)."""
        self._sweep = sc.sweep is not None
        if self.view is None:
            return
        from fleet.view.records import build

        view, cfgs = self.view, list(cfgs)
        self._view_setup = threading.Thread(target=lambda: view.start(*build(sc, cfgs)),
                                            daemon=True)
        self._view_setup.start()

    def start(self, run_id: str, robots: list[str], stages: int) -> None:
        self.console.print(f"[bold]fleet up[/] run [cyan]{run_id}[/]: {', '.join(robots)}")
        self._bar.start()
        self._robots = self._bar.add_task("robots ready", total=len(robots))
        self._stages = self._bar.add_task("stages", total=stages)

    def joined(self, robot: str) -> None:
        self._bar.console.log(f"{robot} joined")
        if self.view is not None:
            self.view.robot_joined(robot, time.time_ns(), how="liveliness token")
        self._bar.advance(self._robots)

    def stage_started(self, stage: int, teacher: str | None) -> None:
        what = "supervised training" if teacher is None else f"meets {teacher}"
        self._bar.console.log(f"stage {stage}: {what}")
        if self.view is not None:
            self.view.event(f"stage {stage}: {what}", stage=stage)

    def stage_done(self, row: dict[str, object]) -> None:
        self._bar.console.log(f"stage {row['stage']}: accuracy {row['accuracy']:.3f}, "
                              f"macro {row['macro_accuracy']:.3f}")
        self._bar.advance(self._stages)
        if self.view is not None:
            cond = f"{row.get('strategy')} n={row.get('n')}" if self._sweep else ""
            self.view.stage_report(int(row["stage"]), str(row.get("student") or "student"),
                                   float(row["accuracy"]), float(row["macro_accuracy"]),
                                   condition=cond, detail=f"outcome {row.get('outcome', 'ok')}")

    def advance(self) -> None:
        """One more unit of work on the stages bar (a DSI session, say)."""
        if self._stages is not None:
            self._bar.advance(self._stages)

    def finish(self, results: dict, mcap: Path | None = None) -> None:
        self._bar.stop()
        if self.view is not None:
            self._finish_view(results, mcap)
        table = Table(title=f"run {results['run_id']} - {results['status']}")
        rows = results["stages"]
        sweep = any("strategy" in r for r in rows) and len(rows) > 4
        cols = ["stage", "teacher", "accuracy", "macro acc.", "pseudo-samples",
                "payload bytes", "message bytes"]
        if sweep:
            cols = ["strategy", "n", "scenario"] + cols
            rows = [r for r in rows if r["stage"] == max(x["stage"] for x in rows)]
            table.title += " (after the last teacher; all stages in results.csv)"
        for col in cols:
            table.add_column(col, justify="right")
        for r in rows:
            cells = [str(r["stage"]), r["teacher"] or "-", f"{r['accuracy']:.3f}",
                     f"{r['macro_accuracy']:.3f}", str(r["pseudo_samples"]), str(r["bytes"]),
                     str(r["message_bytes"])]
            if sweep:
                cells = [str(r["strategy"]), str(r["n"]), str(r["scenario"])] + cells
            table.add_row(*cells)
        self.console.print(table)
        led = results["ledger"]
        self.console.print(f"ledger: {led['total_messages']} messages, {led['total_bytes']} bytes"
                           f" (fleet.mcap: {results['mcap']['messages']} messages, "
                           f"{results['mcap']['bytes']} bytes)")
        for f in results["failures"]:
            self.console.print(f"[red]failure[/]: {f}")

    def _finish_view(self, results: dict, mcap: Path | None) -> None:
        """Robot-to-robot traffic (known once every robot's log is merged), the outcome."""
        view = self.view
        if self._view_setup is not None:
            self._view_setup.join(120)
        if mcap is not None and mcap.exists():
            from recordings.rerun_convert import add_recording

            try:
                add_recording(view, mcap, live=True)
            except Exception as e:  # noqa: BLE001 - the view never fails the run
                view.disable(f"could not add the recorded traffic to the view ({e})")
        failures = results.get("failures") or []
        view.outcome(results["status"], str(failures[0].get("error", "")) if failures else "")
        view.close()
