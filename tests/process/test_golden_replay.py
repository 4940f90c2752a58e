"""Replay every golden recording under several torch CPU kernels: equivalent everywhere.

The goldens were recorded on another machine; here, and under `ATEN_CPU_CAPABILITY=avx2` or
`=default` (which stand in for other CPUs), their floats differ in the last bits, so a replay
must pass as *equivalent* (docs/recordings.md) and fail only on a real change.
"""

from __future__ import annotations

import pytest

from recordings.golden import GOLDEN, MAX_BYTES
from tests.helpers.fleet_runs import run_fleet

GOLDENS = sorted(GOLDEN.glob("*.mcap"))
KERNELS = ["machine", "avx2", "default"]  # "machine": whatever this CPU picks

pytestmark = pytest.mark.process  # `fleet replay` subprocesses


@pytest.mark.timeout(300)
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("mcap", GOLDENS, ids=[p.stem for p in GOLDENS])
def test_golden_replays_equivalently(mcap, kernel, tmp_path):
    assert mcap.stat().st_size < MAX_BYTES
    env = {} if kernel == "machine" else {"ATEN_CPU_CAPABILITY": kernel}
    proc = run_fleet("replay", str(mcap), "--out", str(tmp_path / "replay"), "--quiet", env=env)
    assert proc.returncode == 0, (
        f"{mcap.name} does not replay under ATEN_CPU_CAPABILITY={kernel}: a change beyond float "
        f"rounding (the report names the field and both values).\n{proc.stderr[-3000:]}\n"
        "If the change is intended, re-record with `python -m recordings.golden` "
        "(docs/recordings.md).")
    assert "IDENTICAL" in proc.stderr or "EQUIVALENT" in proc.stderr
