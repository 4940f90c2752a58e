"""Real DSI fleets on loopback: W equals the centralised W, the ledger balances, a plain-zenoh
client's bad statistics get typed errors and change nothing, p2p ends with the same W, Ctrl-C
leaves no robot behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from agents.aggregator import read_state
from agents.config import RobotConfig
from agents.learning.analytic import Statistics
from bus_sim.zenoh_config import robot_config
from fleet import launcher
from fleet import scenario as scenario_mod
from fleet.dsi.check import centralised, rel_diff
from fleet.dsi_config import DsiConfig
from protocol import stats as wire
from tests.fleet_helpers import fleet_cmd, pid_alive, run_fleet

pytestmark = [pytest.mark.fleet, pytest.mark.timeout(300)]  # robot processes, loopback hub

TINY = """name = "{name}"
seed = 0
mode = "dsi"

[dsi]
nodes = {nodes}
topology = "{topology}"
sessions = {sessions}
train_per_session = {train}
test_per_session = 10

[world]
descriptor_dim = 16
"""


def _scenario(tmp: Path, name: str, *, nodes: int = 3, topology: str = "star",
              sessions: int = 6, train: int = 30) -> Path:
    path = tmp / f"{name}.toml"
    path.write_text(TINY.format(name=name, nodes=nodes, topology=topology, sessions=sessions,
                                train=train))
    return path


@pytest.fixture(scope="module")
def star_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dsi")
    toml = _scenario(tmp, "star")
    proc = run_fleet("up", str(toml), "--out", str(tmp / "run"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp / "run", json.loads((tmp / "run" / "results.json").read_text()), proc, toml


def test_star_fleet_w_equals_centralised_w(star_run):
    out, res, proc, toml = star_run
    d = res["dsi"]
    assert res["status"] == "ok" and d["w_equal"] and d["w_max_rel_diff"] <= 1e-9
    assert "EQUAL" in proc.stderr and "max relative" in proc.stderr
    assert d["same_w_everywhere"] and set(d["count_by_node"]) == {"dsi0", "dsi1", "dsi2"}
    assert [r["node"] for r in sorted(d["sessions"], key=lambda r: r["session"])] == \
        ["dsi0", "dsi1", "dsi2"] * 2  # session i -> node i mod 3, in date order
    # Independently: the aggregator's durable total solves to the pooled W of this test.
    sc, _ = scenario_mod.load(toml)
    pooled, _ = centralised(sc, list(range(6)))
    total = wire.unpack_stats(read_state(out / "robots" / "aggregator.total.msgpack")["stats"])
    assert total.count == pooled.count == 6 * 30
    assert rel_diff(total.solve(1.0), pooled.solve(1.0)) <= 1e-9
    robots = {r["id"]: r for r in res["robots"]}
    assert {r["role"] for r in robots.values()} == {"dsi", "aggregator"}
    assert len({r["pid"] for r in robots.values()}) == 4  # separate processes
    assert not any(pid_alive(r["pid"]) for r in robots.values())


def test_star_ledger_senders_receivers_and_mcap_agree(star_run):
    out, res, _, _ = star_run
    led = res["ledger"]
    assert led["total_bytes"] == led["received_bytes"] == res["mcap"]["bytes"] > 0
    assert led["total_messages"] == led["received_messages"] == res["mcap"]["messages"]
    with open(out / "fleet.mcap", "rb") as fh:
        n = size = 0
        kinds = {}
        for _s, _c, msg in make_reader(fh).iter_messages():
            env = msgpack.unpackb(msg.data, strict_map_key=False)
            kinds[env[1]] = kinds.get(env[1], 0) + len(msg.data)
            n += 1
            size += len(msg.data)
    assert (n, size) == (led["total_messages"], led["total_bytes"])
    # The ledger names the statistics encoding sent and its bytes; results list each message.
    sent = {k: v["bytes"] for k, v in led["by_kind"].items() if k in ("stats.raw", "stats.dense")}
    assert sent == {k: v for k, v in kinds.items() if k in sent} and "stats.raw" in sent
    msgs = res["dsi"]["messages"]
    assert len(msgs) == 6 and sum(m["message_bytes"] for m in msgs) == sum(sent.values())
    assert all(m["payload_bytes"] == 30 * (16 * 4 + 4) for m in msgs)  # raw: 30 frames


def test_p2p_fleet_ends_with_the_same_w(tmp_path):
    toml = _scenario(tmp_path, "p2p", nodes=2, topology="p2p", sessions=4, train=40)
    proc = run_fleet("up", str(toml), "--out", str(tmp_path / "run"), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    d = res["dsi"]
    assert d["w_equal"] and d["same_w_everywhere"] and d["w_max_rel_diff"] <= 1e-9
    assert set(d["w_rel_diff_by_robot"]) == {"dsi0", "dsi1"}  # each node's own solve
    assert len({e["w_digest"] for e in d["evals"].values()}) == 1
    assert not any(r["role"] == "aggregator" for r in res["robots"])
    kinds = {m["kind"] for m in d["messages"]}
    assert kinds <= {"stats.raw", "stats.dense"} and kinds  # peers fetched statistics


def _envelope(kind, run, seq, body, src="plain-client", dst="aggregator"):
    return msgpack.packb([1, kind, run, src, dst, seq, 1, time.time_ns(), body])


def _ask(session, run, endpoint, kind, seq, body, src="plain-client"):
    replies = list(session.get(f"fleet/{run}/aggregator/{endpoint}",
                               payload=_envelope(kind, run, seq, body, src), timeout=30))
    assert len(replies) == 1 and replies[0].ok is not None
    env = msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)
    return env[1], env[8]


def _dense_body(seq, s: Statistics) -> dict:
    msg = s.to_message(allow_raw=False)
    return {"seq": seq, **{k: v for k, v in msg.items() if k not in ("v", "mode")}}


def test_plain_zenoh_bad_statistics_get_typed_errors_and_change_nothing(hub, tmp_path):
    run = "plain-dsi"
    cfg = RobotConfig(run=run, robot="aggregator", role="aggregator", index=0, hub=hub,
                      out_dir=str(tmp_path), seed=0, session="", parent_pid=os.getpid(),
                      world={"descriptor_dim": 16},
                      params={"dsi": DsiConfig().model_dump(mode="json")})
    proc = launcher.spawn(cfg, tmp_path)
    try:
        with zenoh.open(robot_config(hub)) as session:
            deadline = time.monotonic() + 120
            while not list(session.liveliness().get(f"fleet/{run}/aggregator/alive")):
                assert time.monotonic() < deadline and proc.exit_code() is None, proc.log_tail()
                time.sleep(0.2)
            rng = np.random.default_rng(0)
            kind, model = _ask(session, run, "model", "model.query", 0, {})
            assert kind == "model.reply" and model["count"] == 0
            C = model["classes"]
            s = Statistics(16, C)
            s.update(rng.standard_normal((50, 16)), rng.integers(0, C, 50))
            good = _dense_body(0, s)
            kind, ack = _ask(session, run, "stats", "stats.dense", 1, good)
            assert (kind, ack["accepted"], ack["count"]) == ("stats.ack", True, 50)
            state_file = tmp_path / "aggregator.total.msgpack"
            before = state_file.read_bytes()
            _, ref = _ask(session, run, "model", "model.query", 2, {})
            tri = np.frombuffer(good["R"], "<f8").copy()
            nan = tri.copy()
            nan[5] = np.nan
            full = s.R
            full[0, 1] += 1.0
            bad = {
                "non_finite": {**good, "seq": 1, "R": nan.tobytes()},
                "asymmetric": {**good, "seq": 1, "R": full.astype("<f8").tobytes()},
                "shape": {**good, "seq": 1, "Q": good["Q"][:-8]},
                "count": {**good, "seq": 1, "count": 0},
                "not_psd": {**good, "seq": 1, "R": (-tri).tobytes()},
            }
            for i, (code, body) in enumerate(bad.items()):
                kind, err = _ask(session, run, "stats", "stats.dense", 3 + i, body)
                assert kind == "error" and err["code"] == "invalid_body", (code, err)
                want = "shape" if code == "asymmetric" else code  # a full R: wrong length
                assert f"[{want}]" in err["detail"]
            kind, err = _ask(session, run, "stats", "stats.dense", 10, {"seq": 1, "R": b""})
            assert kind == "error" and err["code"] == "invalid_body"  # schema: fields missing
            kind, dup = _ask(session, run, "stats", "stats.dense", 11, good)  # re-sent
            assert kind == "stats.ack" and not dup["accepted"] and dup["count"] == 50
            _, after = _ask(session, run, "model", "model.query", 12, {})
            assert after == ref and state_file.read_bytes() == before  # nothing changed
            kind, _ = _ask(session, run, "control", "control.shutdown", 13, {"reason": "done"})
            assert kind == "ack"
        assert launcher.wait_all([proc], 30)
        assert proc.exit_code() == 0
    finally:
        launcher.stop_all([proc], 5)


def test_sigterm_stops_every_dsi_robot(tmp_path):
    toml = _scenario(tmp_path, "term", sessions=25, train=30)
    out = tmp_path / "run"
    proc = subprocess.Popen(fleet_cmd("up", str(toml), "--out", str(out), "--quiet"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pids = {}
    deadline = time.monotonic() + 120
    while len(pids) < 4 and time.monotonic() < deadline:
        for p in Path("/proc").iterdir():
            try:
                cmd = (p / "cmdline").read_bytes().split(b"\0") if p.name.isdigit() else []
            except OSError:
                continue
            for arg in cmd:
                if arg.endswith(b".config.json") and str(out).encode() in arg:
                    pids[arg.decode().rsplit("/", 1)[-1].split(".")[0]] = int(p.name)
        time.sleep(0.2)
    assert len(pids) == 4, pids
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert not any(pid_alive(p) for p in pids.values())
    assert json.loads((out / "results.json").read_text())["status"] == "interrupted"
