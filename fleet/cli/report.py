"""`fleet report RUN.mcap [--json]`: the KT-cost tables of a recording."""

from __future__ import annotations

import json
import sys

from rich.console import Console
from rich.table import Table

from fleet.run.context import EXIT_INVALID
from recordings.files import InputFileError, short
from recordings.fleet_file import BadRecording
from recordings.report import report


def report_command(path: str, as_json: bool) -> int:
    """Exit 0 with the tables; 2 if the recording cannot be read (one line, no traceback)."""
    try:
        rep = report(path)
    except (InputFileError, BadRecording) as e:  # not a regular file, too large, not MCAP,
        print(f"fleet report: {e}", file=sys.stderr)  # not (all) a fleet recording
        return EXIT_INVALID
    except OSError as e:
        print(f"fleet report: {short(path)}: cannot read: {e.strerror}", file=sys.stderr)
        return EXIT_INVALID
    if as_json:
        print(json.dumps(rep, indent=1))
        return 0
    console = Console()
    for title, key in (("per link (sender -> receiver)", "by_link"),
                       ("per message kind", "by_kind"), ("per stage", "by_stage")):
        table = Table(title=title)
        for col in ("", "messages", "bytes", "pseudo-samples"):
            table.add_column(col, justify="right" if col else "left")
        for name, row in rep[key].items():
            table.add_row(name, str(row["messages"]), str(row["bytes"]),
                          str(row["pseudo_samples"]))
        console.print(table)
    console.print(f"total: {rep['total_messages']} messages, {rep['total_bytes']} bytes, "
                  f"{rep['total_pseudo_samples']} pseudo-samples")
    return 0
