"""Faults: the DSI aggregator, then a node, are SIGKILLed mid-run and restarted; the aggregator
reloads its durable total (and finds the nodes' cached publications already summed), the
node rebuilds itself from its journal and continues its sequence; the fleet ends with the
centralised W."""

from __future__ import annotations

import json

import pytest

from tests.helpers.fleet_runs import pid_alive, run_fleet

pytestmark = pytest.mark.process  # real robot processes over a loopback hub

SCENARIO = """
name = "dsi-restart"
seed = 0
mode = "dsi"
[dsi]
nodes = 3
sessions = 9
train_per_session = 100
test_per_session = 40
eval_every = 0
table = false
[world]
descriptor_dim = 64
[[faults]]
kind = "restart"
stage = 4
[[faults]]
kind = "restart"
robot = "dsi1"
stage = 6
"""


@pytest.mark.timeout(300)
def test_aggregator_restart_ends_with_the_same_w(tmp_path):
    toml = tmp_path / "restart.toml"
    toml.write_text(SCENARIO)
    out = tmp_path / "run"
    proc = run_fleet("up", str(toml), "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "ok" and res["failures"] == []
    agg, node = res["faults"]
    assert (agg["robot"], agg["stage"], agg["killed_exit_code"]) == ("aggregator", 4, -9)
    assert (node["robot"], node["stage"], node["killed_exit_code"]) == ("dsi1", 6, -9)
    assert res["dsi"]["w_equal"] and res["dsi"]["w_max_rel_diff"] < 1e-12
    log = (out / "robots" / "aggregator.log").read_text()
    assert "restored" in log  # the new aggregator started from the durable total
    assert "restored 2 units from the journal" in (out / "robots" / "dsi1.log").read_text()
    assert (out / "robots" / "aggregator.killed-4.log").exists()
    seqs = [r["seq"] for r in res["dsi"]["sessions"] if r["node"] == "dsi1"]
    assert seqs == [0, 1, 2] and all(r["accepted"] for r in res["dsi"]["sessions"])
    assert not any(pid_alive(r["pid"]) for r in res["robots"])


def test_restart_is_refused_in_a_ccl_scenario(tmp_path):
    from fleet.scenario import ScenarioError, parse

    with pytest.raises(ScenarioError, match="restart"):
        parse('name = "x"\n[[faults]]\nkind = "restart"\nstage = 1\n')
