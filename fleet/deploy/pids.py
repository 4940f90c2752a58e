"""The live robot processes of a run folder, found by the config file on their command line."""

from __future__ import annotations

import os
from pathlib import Path

CONFIG_SUFFIX = ".config.json"


def robot_pids(robots_dir: Path) -> dict[str, int]:
    """Robot id -> pid of every live `agents.run` process started with a config file of
    `robots_dir` (`<id>.config.json`; a relative path is resolved against the process's
    working directory). Processes that vanish while being read are skipped."""
    here = Path(robots_dir).resolve()
    found: dict[str, int] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            args = (proc / "cmdline").read_bytes().decode(errors="replace").split("\0")
            if "agents.run" not in args:
                continue
            cwd = Path(os.readlink(proc / "cwd"))
        except OSError:
            continue
        for a in args:
            if a.endswith(CONFIG_SUFFIX) and (cwd / a).resolve().parent == here:
                found[Path(a).name[:-len(CONFIG_SUFFIX)]] = int(proc.name)
    return found
