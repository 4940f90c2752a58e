"""`fleet up --rerun` where no viewer can open: the run's own table and exit code, one warning."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers.fleet_runs import small_scenario

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]


def test_rerun_with_no_display_and_no_venv_on_path(tmp_path):
    fleet = Path(sys.executable).parent / "fleet"  # as /path/to/venv/bin/fleet, venv not on PATH
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET", "VIRTUAL_ENV")}
    env["PATH"] = "/usr/bin:/bin"
    out = tmp_path / "run"
    proc = subprocess.run([str(fleet), "up", str(small_scenario(tmp_path)), "--out", str(out),
                           "--rerun"], capture_output=True, text=True, timeout=280, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    warnings = [line for line in proc.stderr.splitlines() if "warning" in line.lower()]
    assert len(warnings) == 1, warnings
    assert "--rerun-save FILE" in warnings[0] and "display" in warnings[0]  # viewer was found
    assert "run small-" in proc.stderr and "teacher3" in proc.stderr  # the results table
    assert json.loads((out / "results.json").read_text())["status"] == "ok"
