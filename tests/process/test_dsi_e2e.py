"""Real DSI fleets on loopback: nodes publish their statistics, W equals the centralised W,
the ledger balances (a publication is received once per subscriber), a plain zenoh
subscriber sees every publication, a plain-zenoh client's bad statistics get typed errors
and change nothing, p2p nodes (one of them joining late) end with the centralised W, Ctrl-C
leaves no robot behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import msgpack
import msgspec
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from agents.aggregator import read_state
from agents.config import RobotConfig
from agents.dsi_config import DsiConfig
from agents.learning.analytic import Statistics
from agents.learning.analytic.fleet_data import centralised, rel_diff
from bus_sim.world import World, WorldConfig
from bus_sim.zenoh_config import robot_config
from fleet import scenario as scenario_mod
from fleet.deploy import launcher
from tests.helpers.fleet_runs import fleet_cmd, pid_alive, run_fleet, wait_robot_pids

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]  # robot processes, loopback hub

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
              sessions: int = 6, train: int = 30, extra: str = "") -> Path:
    path = tmp / f"{name}.toml"
    text = TINY.format(name=name, nodes=nodes, topology=topology, sessions=sessions,
                       train=train)
    path.write_text(text.replace("[world]", extra + "\n[world]"))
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
    assert res["status"] == "ok" and d["w_equal"] and d["w_max_rel_diff"] <= 1e-12
    assert "EQUAL" in proc.stderr and "max relative" in proc.stderr
    assert d["same_w_everywhere"] and set(d["count_by_node"]) == {"dsi0", "dsi1", "dsi2"}
    assert [r["node"] for r in sorted(d["sessions"], key=lambda r: r["session"])] == \
        ["dsi0", "dsi1", "dsi2"] * 2  # session i -> node i mod 3, in date order
    # Independently: the aggregator's durable total solves to the pooled W of this test, over
    # the samples released (a class with one pending sample waits: min_class_count = 2).
    sc, _ = scenario_mod.load(toml)
    pooled, _ = centralised(World(sc.world, seed=sc.seed), sc.dsi, sc.seed, list(range(6)))
    state = read_state(out / "robots" / "aggregator.total.msgpack")
    total = Statistics.from_message(state.stats)
    assert total.count == pooled.count == 6 * 30 - d["withheld_at_end"] == d["pooled_count"]
    assert d["admitted_count"] == 6 * 30 and d["withheld_at_end"] > 0
    assert rel_diff(total.solve(1.0), pooled.solve(1.0)) <= 1e-12
    robots = {r["id"]: r for r in res["robots"]}
    assert {r["role"] for r in robots.values()} == {"dsi", "aggregator"}
    assert len({r["pid"] for r in robots.values()}) == 4  # separate processes
    assert not any(pid_alive(r["pid"]) for r in robots.values())


def test_star_ledger_senders_receivers_and_mcap_agree(star_run):
    out, res, _, _ = star_run
    led = res["ledger"]
    assert led["total_bytes"] == res["mcap"]["bytes"] > 0
    assert led["total_messages"] == res["mcap"]["messages"]
    with open(out / "fleet.mcap", "rb") as fh:
        n = size = 0
        kinds: dict[str, int] = {}
        for _s, _c, msg in make_reader(fh).iter_messages():
            env = msgpack.unpackb(msg.data, strict_map_key=False)
            kinds[env[1]] = kinds.get(env[1], 0) + len(msg.data)
            n += 1
            size += len(msg.data)
    assert (n, size) == (led["total_messages"], led["total_bytes"])
    # Queries and replies are received once; a statistics publication by its one subscriber
    # (the aggregator), a receipt by every node (3): nothing else crossed.
    receipts = kinds["stats.receipt"]
    assert led["received_bytes"] == led["total_bytes"] + 2 * receipts
    # The ledger names the statistics encoding sent and its bytes; results list each message.
    sent = {k: v["bytes"] for k, v in led["by_kind"].items() if k in ("stats.raw", "stats.dense")}
    assert sent == {k: v for k, v in kinds.items() if k in sent} and list(sent) == ["stats.dense"]
    msgs = res["dsi"]["messages"]
    assert len(msgs) == 6 and sum(m["message_bytes"] for m in msgs) == sum(sent.values())
    assert all(m["payload_bytes"] == 8 * (16 * 17 // 2 + 16 * 23 + 23) for m in msgs)
    from fleet.replay.privacy import audit

    a = audit(out / "fleet.mcap")  # allow_raw = false by default: no feature row left
    assert a.violations == [] and a.dsi_messages == {"dense": 6} and a.dsi_raw_rows == 0


def test_p2p_fleet_with_a_late_joiner_ends_with_the_centralised_w(tmp_path):
    toml = _scenario(tmp_path, "p2p", nodes=3, topology="p2p", sessions=6, train=40,
                     extra="late_join_after = 3")
    proc = run_fleet("up", str(toml), "--out", str(tmp_path / "run"), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "run" / "results.json").read_text())
    d = res["dsi"]
    assert d["w_equal"] and d["w_max_rel_diff"] <= 1e-12
    assert set(d["w_rel_diff_by_robot"]) == {"dsi0", "dsi1", "dsi2"}  # each node's own sum
    assert set(d["count_by_node"].values()) == {d["pooled_count"]}
    assert not any(r["role"] == "aggregator" for r in res["robots"])
    assert [r["node"] for r in d["sessions"]][:3] == ["dsi0", "dsi1", "dsi0"]  # dsi2 late
    kinds = {m["kind"] for m in d["messages"]}
    assert kinds == {"stats.dense"}  # peers' increments, published
    assert d["late_joined_after_units"] == {"dsi2": 3}


def test_a_plain_zenoh_subscriber_sees_every_statistics_publication(hub, tmp_path):
    """Not our code: a bare zenoh subscriber on the fleet's keys, on a hub we did not start
    from `fleet up`; the robots join it like any client."""
    run = "plain-sub"
    seen: list[list] = []
    with zenoh.open(robot_config(hub)) as session:
        session.declare_subscriber(f"fleet/{run}/*/stats", lambda s: seen.append(
            msgpack.unpackb(s.payload.to_bytes(), strict_map_key=False)))
        procs = []
        try:
            params = {"dsi": DsiConfig(nodes=2, sessions=2, train_per_session=30,
                                       test_per_session=10).model_dump(mode="json"),
                      "peers": ["dsi0", "dsi1"], "aggregator": "aggregator"}
            for i, (rid, role) in enumerate((("aggregator", "aggregator"), ("dsi0", "dsi"),
                                             ("dsi1", "dsi"))):
                cfg = RobotConfig(run=run, robot=rid, role=role, index=i, hub=hub,
                                  out_dir=str(tmp_path), seed=0, session="",
                                  parent_pid=os.getpid(), world={"descriptor_dim": 16},
                                  params=params)
                procs.append(launcher.spawn(cfg, tmp_path))
            for rid in ("aggregator", "dsi0", "dsi1"):
                deadline = time.monotonic() + 120
                while not list(session.liveliness().get(f"fleet/{run}/{rid}/alive")):
                    assert time.monotonic() < deadline, rid
                    time.sleep(0.2)
            for i, rid in enumerate(("dsi0", "dsi1")):
                date = World(WorldConfig(descriptor_dim=16), seed=0).training_dates[i]
                body = {"session": i, "date": date, "shard": 0}
                replies = list(session.get(f"fleet/{run}/{rid}/control", timeout=60, payload=(
                    _envelope("control.dsi_session", run, i, body, src="supervisor",
                              dst=rid))))  # this client plays the supervisor
                env = msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)
                assert env[1] == "control.dsi_session_report" and env[8]["accepted"]
            for rid in ("aggregator", "dsi0", "dsi1"):
                list(session.get(f"fleet/{run}/{rid}/control", timeout=30, payload=_envelope(
                    "control.shutdown", run, 9, {"reason": "done"}, src="supervisor",
                    dst=rid)))
            assert launcher.wait_all(procs, 30)
        finally:
            launcher.stop_all(procs, 5)
    kinds = [(e[1], e[3]) for e in seen]
    assert kinds.count(("stats.dense", "dsi0")) == 1 and kinds.count(("stats.dense", "dsi1")) == 1
    assert kinds.count(("stats.receipt", "aggregator")) == 2
    assert not any(k == "stats.raw" for k, _ in kinds)  # allow_raw = false: no feature row


def _envelope(kind, run, seq, body, src="plain-client", dst="aggregator"):
    return msgpack.packb([1, kind, run, src, dst, seq, 1, time.time_ns(), body])


def _ask(session, run, endpoint, kind, seq, body, src="plain-client"):
    replies = list(session.get(f"fleet/{run}/aggregator/{endpoint}",
                               payload=_envelope(kind, run, seq, body, src), timeout=30))
    assert len(replies) == 1 and replies[0].ok is not None
    env = msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)
    return env[1], env[8]


def _dense_body(seq, s: Statistics) -> dict:
    """The plain msgpack map a third-party client sends (docs/protocol.md)."""
    return msgspec.to_builtins(s.to_message(allow_raw=False, seq=seq), builtin_types=(bytes,))


def test_plain_zenoh_bad_statistics_get_typed_errors_and_change_nothing(hub, tmp_path):
    run = "plain-dsi"
    cfg = RobotConfig(run=run, robot="aggregator", role="aggregator", index=0, hub=hub,
                      out_dir=str(tmp_path), seed=0, session="", parent_pid=os.getpid(),
                      world={"descriptor_dim": 16},
                      params={"dsi": DsiConfig().model_dump(mode="json"),
                              "peers": ["plain-client"]})  # a node of this run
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
            kind, err = _ask(session, run, "stats", "stats.dense", 13, {**good, "seq": 9},
                             src="stranger")  # statistics count only from the run's nodes
            assert kind == "error" and err["code"] == "rejected", err
            kind, err = _ask(session, run, "control", "control.shutdown", 14, {"reason": "x"})
            assert kind == "error" and err["code"] == "forbidden", err  # not a supervisor
            _, after = _ask(session, run, "model", "model.query", 15, {})
            assert after == ref and state_file.read_bytes() == before  # nothing changed
            kind, _ = _ask(session, run, "control", "control.shutdown", 16, {"reason": "done"},
                           src="supervisor")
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
    pids = wait_robot_pids(out, 4, timeout=120)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert not any(pid_alive(p) for p in pids.values())
    assert json.loads((out / "results.json").read_text())["status"] == "interrupted"


def test_a_chunked_dsi_run_replays_identically_and_passes_the_audit(tmp_path):
    """512-d dense increments travel as two 1 MiB chunks each; replayed robot by robot, every
    robot sends the same bytes again (the aggregator reassembles the recorded chunks)."""
    toml = _scenario(tmp_path, "chunks", nodes=2, sessions=3, train=50)
    toml.write_text(toml.read_text().replace("descriptor_dim = 16", "descriptor_dim = 512"))
    run = tmp_path / "run"
    proc = run_fleet("up", str(toml), "--out", str(run), "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = json.loads((run / "results.json").read_text())["dsi"]
    assert d["w_equal"] and {m["kind"] for m in d["messages"]} == {"stats.dense.chunk"}
    assert all(m["chunks"] == 2 for m in d["messages"])
    rep = run_fleet("replay", str(run / "fleet.mcap"), "--out", str(tmp_path / "replay"),
                    "--quiet")
    assert rep.returncode == 0 and "IDENTICAL" in rep.stderr, rep.stderr[-3000:]
    from fleet.replay.privacy import audit

    a = audit(run / "fleet.mcap")
    assert a.violations == [] and a.dsi_chunked == 3 and a.dsi_max_cosine < 0.999
