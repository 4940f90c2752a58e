"""Helpers for the multi-process tests: small scenarios and process checks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from fleet import scenario as sc


def small_scenario(tmp: Path, *, name: str = "small", teachers: int = 3, hidden: int = 256,
                   n: int = 2, strategy: str = "rr") -> Path:
    """The quickstart with a narrow MLP and few pseudo-samples, so a run takes seconds."""
    text = (sc.default_text()
            .replace('name = "quickstart"', f'name = "{name}"')
            .replace("teachers = 3", f"teachers = {teachers}")
            .replace("hidden = 4096", f"hidden = {hidden}")
            .replace("n = 10 ", f"n = {n} ")
            .replace('strategy = "rr"', f'strategy = "{strategy}"'))
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def fleet_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli", *args]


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
