"""Helpers for the multi-process tests: small scenarios and process checks."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from fleet import scenario as sc
from fleet.deploy.pids import robot_pids


class StaleReplacement(AssertionError):
    """A test derives a scenario by text replacement, and the text no longer holds the old part."""


def replace_exactly(text: str, old: str, new: str, count: int = 1) -> str:
    """`text.replace(old, new)`, failing loudly unless `old` occurs exactly `count` times."""
    found = text.count(old)
    if found != count:
        raise StaleReplacement(f"expected {count} occurrence(s) of {old!r} to replace, found "
                               f"{found}: the scenario this test derives from has changed")
    return text.replace(old, new)


def small_scenario(tmp: Path, *, name: str = "small", teachers: int = 3, hidden: int = 256,
                   n: int = 2, strategy: str = "rr") -> Path:
    """The quickstart with a narrow MLP and few pseudo-samples, so a run takes seconds."""
    text = sc.default_text()
    for old, new in (('name = "quickstart"', f'name = "{name}"'),
                     ("teachers = 3", f"teachers = {teachers}"),
                     ("hidden = 4096", f"hidden = {hidden}"),
                     ("n = 10 ", f"n = {n} "),
                     ('strategy = "rr"', f'strategy = "{strategy}"')):
        text = replace_exactly(text, old, new)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def fleet_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli.main", *args]


def run_fleet(*args: str, timeout: float = 300,
              env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    full = None if env is None else {**os.environ, **env}
    return subprocess.run(fleet_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          env=full)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not a live robot
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def wait_robot_pids(out: Path, want: int, timeout: float = 150) -> dict[str, int]:
    """Robot id -> pid of the run in `out`, once at least `want` robots have started."""
    deadline = time.monotonic() + timeout
    found: dict[str, int] = {}
    while time.monotonic() < deadline:
        found = robot_pids(Path(out) / "robots")
        if len(found) >= want:
            return found
        time.sleep(0.2)
    raise AssertionError(f"robots did not start: {found}")
