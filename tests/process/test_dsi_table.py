"""The DSI table's fleet runs (studies.dsi.table): a class-incremental ACIL-REG fleet of node
processes and an aggregator keeps the aggregator's W after every session, and each equals the
in-process ACILReg's W on the same data, with the same accuracy."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.dsi.table import in_process_check, scenario_text
from tests.helpers.fleet_runs import run_fleet

pytestmark = [pytest.mark.process, pytest.mark.timeout(600)]  # robot processes, loopback hub

SMALL = {"nodes": 2, "sessions": 6, "districts": 3, "train_per_session": 40,
         "test_per_session": 15, "dim": 16}


def test_fleet_acil_reg_w_after_every_session_equals_the_in_process_w(tmp_path):
    text = scenario_text("table-small", 1, SMALL, backbone="netvlad", pattern=2,
                         learner="acil-reg", buffer=32, buffer_seed=1, keep_models=True,
                         eval_every=1)
    toml = tmp_path / "small.toml"
    toml.write_text(text)
    proc = run_fleet("up", str(toml), "--out", str(tmp_path / "run"), "--quiet", timeout=500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    assert res["status"] == "ok" and res["dsi"]["w_equal"] and res["dsi"]["learner"] == "acil-reg"
    kept = np.load(tmp_path / "run" / "models.npz")
    assert list(kept["units"]) == [1, 2, 3, 4, 5, 6] and kept["W"].shape[1] == 32
    check = in_process_check(text, tmp_path / "run" / "models.npz", check_every=1)
    assert [p["session"] for p in check["curve"]] == [1, 2, 3, 4, 5, 6]
    for p in check["curve"]:
        assert p["count"] == p["in_process_count"] > 0
        assert p["w_rel_diff"] <= 1e-12
        assert p["avg_acc"] == p["in_process_avg_acc"]
        assert p["macro_acc"] == p["in_process_macro_acc"]
    assert len(check["lambda"]) == 1 and check["expansion"] == 32  # one head, E = 32
