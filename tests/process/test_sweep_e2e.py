"""A small sweep through the fleet: --only reproduces the sweep's rows, the in-process engine
gives the same numbers, and the ledger's bytes are what the encodings predict."""

from __future__ import annotations

import csv
import json

import pytest

from protocol import pseudo
from tests.helpers.fleet_runs import run_fleet

pytestmark = [pytest.mark.process, pytest.mark.timeout(400)]  # robot processes, loopback hub

SWEEP = """
name = "sweep"
seed = 3
[ccl]
p_enc = "f16"
[sweep]
strategies = ["rr", "entropy", "us", "replay", "prior"]
n = [1, 3]
scenarios = [2]
upper_bound = false
[learning]
hidden = 64
"""


def _rows(path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    toml = tmp / "sweep.toml"
    toml.write_text(SWEEP)
    full = run_fleet("up", str(toml), "--out", str(tmp / "full"), "--quiet")
    assert full.returncode == 0, full.stderr[-3000:]
    return tmp, toml


def test_sweep_writes_every_condition_and_the_reports(sweep):
    tmp, _ = sweep
    rows = _rows(tmp / "full" / "results.csv")
    got = {(r["strategy"], r["n"], r["scenario"], r["stage"]) for r in rows}
    assert got == {(s, n, "2", st) for s in ("rr", "entropy", "us", "replay", "prior")
                   for n in ("1", "3") for st in ("0", "1", "2", "3")}
    for name in ("fig_c.png", "summary.md", "levels.json"):
        assert (tmp / "full" / name).stat().st_size > 0
    assert "| Entropy ≥ RR, especially at small N |" in (tmp / "full" / "summary.md").read_text()


def test_only_reproduces_the_sweep_rows_exactly(sweep):
    tmp, toml = sweep
    one = run_fleet("up", str(toml), "--out", str(tmp / "one"), "--quiet",
                    "--only", "strategy=entropy,n=3")
    assert one.returncode == 0, one.stderr[-3000:]
    full = [r for r in _rows(tmp / "full" / "results.csv")
            if r["strategy"] == "entropy" and r["n"] == "3"]
    assert _rows(tmp / "one" / "results.csv") == full
    # The one-cell run replays live with exactly its own conditions (recorded in fleet.mcap).
    rep = run_fleet("replay", str(tmp / "one" / "fleet.mcap"), "--live", "--exact", "--quiet",
                    "--out", str(tmp / "one-replay"))
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "IDENTICAL" in rep.stderr


def test_fleet_equals_in_process_engine(sweep):
    from agents.experience import LazySessions
    from agents.learning.ccl.experiment import ExperimentConfig, run_condition
    from agents.learning.ccl.wire import WireEncoding
    from agents.learning.mlp import TrainConfig
    from bus_sim.world import World, WorldConfig

    tmp, _ = sweep
    world = World(WorldConfig(), seed=3)
    rows = run_condition(LazySessions(world), world.features(world.test_date),
                         world.num_classes, "rr", 1, 2, seed=3, encoding=WireEncoding(p="f16"),
                         config=ExperimentConfig(train=TrainConfig(hidden=64)))
    fleet = sorted((r for r in _rows(tmp / "full" / "results.csv")
                    if r["strategy"] == "rr" and r["n"] == "1"), key=lambda r: int(r["stage"]))
    for a, b in zip(rows, fleet, strict=True):
        assert float(b["accuracy"]) == a["accuracy"]
        assert float(b["macro_accuracy"]) == a["macro_accuracy"]
        assert int(b["pseudo_samples"]) == a["pseudo_samples"]
        assert int(b["bytes"]) == a["bytes"]


def test_ledger_bytes_equal_the_encodings_prediction(sweep):
    tmp, _ = sweep
    res = json.loads((tmp / "full" / "results.json").read_text())
    C = 64
    per_row = pseudo.khot_row_bytes(10, C) + pseudo.p_row_bytes("f16", C, 10)
    for r in res["stages"]:
        if r["stage"] > 0 and r["strategy"] in ("rr", "entropy"):  # all k-hot rows
            assert r["bytes"] == r["pseudo_samples"] * per_row
        if r["stage"] > 0 and r["strategy"] in ("us", "replay"):  # all dense f16 rows
            assert r["bytes"] == r["pseudo_samples"] * (2 * C + pseudo.p_row_bytes("f16", C, 10))
    exchanged = sum(r["message_bytes"] for r in res["stages"])
    kinds = res["ledger"]["by_kind"]
    kt = sum(kinds[k]["bytes"] for k in ("classes.query", "classes.reply", "program.query",
                                         "program.pseudo", "cpm.query", "cpm.reply"))
    assert exchanged == kt


def test_privacy_audit_of_the_sweep_recording(sweep):
    from fleet.replay.privacy import audit

    tmp, _ = sweep
    a = audit(tmp / "full" / "fleet.mcap")
    assert a.violations == []
    assert a.dense_rows["us"] > 0 and a.dense_rows["replay"] > 0  # checked, and allowed
    assert a.query_rows > 0 and a.kinds["cpm.query"] > 0  # Prior's declared queries
