"""scenarios/faults.toml: lossy narrow links, duplicates, a teacher killed mid-transfer and one
hung; the run completes, names every fault and how it ended, and leaves no process."""

from __future__ import annotations

import json

import pytest

from tests.helpers.fleet_runs import pid_alive, run_fleet
from tests.helpers.paths import ROOT

pytestmark = pytest.mark.process  # real robot processes over a loopback hub



@pytest.mark.timeout(300)
def test_faults_scenario(tmp_path):
    out = tmp_path / "faults"
    proc = run_fleet("up", str(ROOT / "scenarios" / "faults.toml"), "--out", str(out),
                     "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "ok" and res["failures"] == []
    kinds = {(f["kind"], f["stage"]): f for f in res["faults"]}
    assert set(kinds) == {("drop", 1), ("duplicate", 1), ("kill", 2), ("stop", 3)}
    assert all("outcome" in f for f in res["faults"])
    assert kinds[("kill", 2)]["robot_exit_code"] == -9
    assert kinds[("kill", 2)]["outcome"].startswith("BusUnavailable")
    assert kinds[("stop", 3)]["outcome"].startswith("BusUnavailable")
    assert kinds[("stop", 3)]["robot_exit_code"] == 0  # continued, then shut down in order
    enc = {e["stage"]: e for e in res["encounters"]}
    assert (enc[1]["bandwidth_bps"], enc[1]["window_s"]) == (64000.0, 10.0)
    assert 0 < enc[1]["bytes_delivered"] <= 80_000 and enc[1]["outcome"] == "ok"
    # The student finished every stage, learning nothing from the lost teachers.
    acc = [s["accuracy"] for s in res["stages"]]
    assert len(acc) == 4 and acc[2] == acc[1] and acc[3] == acc[1]
    assert enc[1]["messages_lost"] > 0 and res["ledger"]["lost_messages"] > 0  # the drops
    assert res["mcap"]["incomplete_parts"] == ["teacher2"]
    assert not any(pid_alive(r["pid"]) for r in res["robots"])
