"""The terminal view of a run (rich): robots joining, the mode's work advancing, the results
table (its rows and columns are the mode's: `Mode.table_rows`)."""

from __future__ import annotations

import re
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as RichProgress
from rich.table import Table

if TYPE_CHECKING:
    from agents.config import RobotConfig
    from fleet.scenario import Scenario


# A row of the results table: column heading -> value, in column order (the mode's words).
Row = dict[str, object]
OK = "ok"
# "fleet/<run>/<robot>/<endpoint>" in an error: said as "<robot>'s <endpoint> endpoint".
_KEY = re.compile(r"fleet/[A-Za-z0-9_\-]+/([A-Za-z0-9_\-]+)/([a-z_]+)")
# What each mode's progress bar counts (the living fleet: clock ticks of virtual time).
_BAR = {"ccl": "stages", "dsi": "sessions", "living": "ticks"}


def plain_outcome(text: object) -> str:
    """An outcome as a person reads it: "ok", or what failed without the exception's class
    name and with keys said as robots ("BusUnavailable: unavailable: no reply from
    fleet/r/teacher2/program within 5 s" -> "no reply from teacher2's program endpoint
    within 5 s")."""
    s = str(text or OK).strip()
    if s == OK:
        return OK
    s = re.sub(r"^[A-Z][A-Za-z]*(Error|Exception|Unavailable|Failed|Timeout)?: ", "", s)
    s = re.sub(r"^unavailable: ", "", s)
    return _KEY.sub(lambda mt: f"{mt.group(1)}'s {mt.group(2)} endpoint", s)


def cell(value: object) -> str:
    """One table cell: accuracies to 3 decimals, counts with thousands separators."""
    if value is None or value == "":
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def results_table(title: str, rows: list[Row]) -> Table:
    """The results table: one column per key of the rows (in order), numbers right-aligned;
    an `outcome` column other than "ok" in red."""
    table = Table(title=title)
    cols = list(rows[0]) if rows else []
    for col in cols:
        numeric = all(isinstance(r.get(col), int | float) for r in rows)
        table.add_column(col, justify="right" if numeric else "left",
                         overflow="fold", no_wrap=False)
    for r in rows:
        cells = [cell(r.get(c)) for c in cols]
        style = "red" if str(r.get("outcome", OK)) != OK else None
        table.add_row(*cells, style=style)
    return table


def outcome_title(results: dict, rows: list[Row]) -> str:
    """`run ID - STATUS`, and how many rows of the table did not end "ok"."""
    title = f"run {results['run_id']} - {results['status']}"
    bad = [r for r in rows if str(r.get("outcome", OK)) != OK]
    if bad:
        title += f", {len(bad)} of {len(rows)} rows failed (see outcome)"
    if any("strategy" in r for r in rows):
        title += " (after the last teacher; all stages in results.csv)"
    return title


class Progress:
    def __init__(self, *, quiet: bool = False) -> None:
        # log_path=False: a progress line ends with what happened, not with this file's name.
        self.console = Console(stderr=True, quiet=quiet, log_path=False)
        self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(),
                                 console=self.console, transient=False)
        self._robots = self._stages = None
        self.view = None  # a recordings.rerun_view.FleetView when --rerun is on
        self._view_setup: threading.Thread | None = None
        self._sweep = False
        self._mode = "ccl"
        self._bar_label = "stages"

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
        self._mode = sc.mode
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
        self._bar_label = _BAR.get(self._mode, "stages")
        self._stages = self._bar.add_task(self._bar_label, total=stages)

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
        outcome = plain_outcome(row.get("outcome"))
        met = f" ({row['teacher']})" if row.get("teacher") else ""
        failed = "" if outcome == OK else f"; FAILED: {outcome}"
        self._bar.console.log(f"stage {row['stage']}{met}: accuracy {row['accuracy']:.3f}, "
                              f"macro {row['macro_accuracy']:.3f}{failed}",
                              style="red" if failed else None, markup=False)
        self._bar.advance(self._stages)
        if self.view is not None:
            cond = f"{row.get('strategy')} n={row.get('n')}" if self._sweep else ""
            self.view.stage_report(int(row["stage"]), str(row.get("student") or "student"),
                                   float(row["accuracy"]), float(row["macro_accuracy"]),
                                   condition=cond, detail=f"outcome {row.get('outcome', 'ok')}")

    def advance(self, **counts: int) -> None:
        """One more unit of the mode's work on its bar (a DSI session, a clock tick); `counts`
        (a living fleet's encounters and exchanges so far, say) are shown beside the bar."""
        if self._stages is not None:
            what = ", ".join(f"{n:,} {name}" for name, n in counts.items())
            self._bar.update(self._stages, advance=1,
                             description=f"{self._bar_label} ({what})" if what else None)

    def finish(self, results: dict, mcap: Path | None = None) -> None:
        """The results table (`results["stages"]` holds the mode's table rows), the ledger
        and every failure."""
        self._bar.stop()
        if self.view is not None:
            self._finish_view(results, mcap)
        rows: list[Row] = results["stages"]
        self.console.print(results_table(outcome_title(results, rows), rows))
        led = results["ledger"]
        self.console.print(f"ledger: {led['total_messages']} messages, {led['total_bytes']} bytes"
                           f" (fleet.mcap: {results['mcap']['messages']} messages, "
                           f"{results['mcap']['bytes']} bytes)")
        for f in results["failures"]:
            who = f"{f['robot']}: " if f.get("robot") else ""
            what = f.get("error") or f"exited with code {f.get('exit_code')}"
            self.console.print(f"[red]failure[/]: {escape(who + plain_outcome(what))}",
                               highlight=False)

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
