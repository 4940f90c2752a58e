"""The red team's attacks, made by a plain client that holds only the outsider's credential,
against a living fleet and a DSI fleet while they run: a forged robot's status reports, a
forged clock tick, another run's statistics re-addressed as dsi0, a shutdown of a robot. Each
run gives the same numbers as the same scenario and seed without the attacker; the attacks that
reach a robot are counted as rejected, the others never reach one."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from protocol import live as lv
from protocol.envelope import decode, encode
from recordings.replay import load
from tests.helpers.fleet_runs import fleet_cmd, run_fleet
from tests.helpers.live import live_scenario
from tests.helpers.paths import ROOT
from tests.helpers.plain_zenoh import client, credential

pytestmark = [pytest.mark.process, pytest.mark.timeout(900)]

DSI = """name = "{name}"
seed = 0
mode = "dsi"

[dsi]
nodes = 3
topology = "star"
sessions = 6
train_per_session = 30
test_per_session = 10

[world]
descriptor_dim = 16
"""


def _hub_and_run(out: Path, proc: subprocess.Popen, timeout: float = 120) -> tuple[str, str]:
    """The run's hub endpoint and run id, from the first robot config the run writes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for path in (out / "robots").glob("*.config.json"):
            try:
                cfg = json.loads(path.read_text())
            except (OSError, ValueError):
                continue  # being written
            return cfg["hub"], cfg["run"]
        assert proc.poll() is None, "the run ended before a robot was planned"
        time.sleep(0.05)
    raise AssertionError("no robot config appeared")


class Attacker(threading.Thread):
    """Repeats `attacks(session, run)` until stopped; collects what the attacks got back."""

    def __init__(self, hub: str, run: str, cred: str, attacks) -> None:  # noqa: ANN001
        super().__init__(daemon=True)
        self.hub, self.run_id, self.cred, self.attacks = hub, run, cred, attacks
        self.stop, self.rounds, self.replies, self.error = threading.Event(), 0, [], None

    def run(self) -> None:
        try:
            with client(self.hub, self.cred) as s:
                while not self.stop.is_set():
                    self.replies += self.attacks(s, self.run_id)
                    self.rounds += 1
                    time.sleep(0.05)
        except Exception as e:  # noqa: BLE001 - said by the test
            self.error = e


def _attacked(path: Path, out: Path, env: dict[str, str], attacks) -> tuple[dict, Attacker]:  # noqa: ANN001
    proc = subprocess.Popen(fleet_cmd("up", str(path), "--out", str(out), "--quiet"),
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    try:
        hub, run = _hub_and_run(out, proc)
        attacker = Attacker(hub, run, credential("outsider", env), attacks)
        attacker.start()
        _, err = proc.communicate(timeout=800)
    finally:
        if proc.poll() is None:
            proc.kill()
    attacker.stop.set()
    attacker.join(10)
    assert proc.returncode == 0, err[-3000:]
    assert attacker.error is None and attacker.rounds >= 3, (attacker.error, attacker.rounds)
    return json.loads((out / "results.json").read_text()), attacker


def _put(s: zenoh.Session, key: str, body, run: str, src: str, seq: int) -> None:  # noqa: ANN001
    s.put(key, encode(body, run=run, src=src, dst="everyone", seq=seq, stage=0,
                      t=time.time_ns()))


def _shutdown(s: zenoh.Session, run: str, robot: str) -> list[bytes]:
    req = [1, "control.shutdown", run, "supervisor", robot, 0, 0, time.time_ns(),
           {"reason": "the red team"}]
    return [r.ok.payload.to_bytes() for r in s.get(f"fleet/{run}/{robot}/control",
                                                     payload=msgpack.packb(req), timeout=1)
            if r.ok is not None]


def _rejected(res: dict) -> dict[str, int]:
    return {why: n["messages"] for why, n in res["ledger"]["rejected"].items()}


def test_a_living_fleet_is_not_moved_by_an_outsider(tmp_path):
    path = live_scenario(tmp_path, "redteam-live", duration=100)
    env = {**os.environ, "FLEET_SECRET": "red-team-" + secrets.token_hex(8)}
    clean = run_fleet("up", str(path), "--out", str(tmp_path / "clean"), "--quiet",
                      timeout=800, env=env)
    assert clean.returncode == 0, clean.stderr[-3000:]
    clean_res = json.loads((tmp_path / "clean" / "results.json").read_text())
    report = lv.StatusReport(t=1, accuracy=1.0, macro_accuracy=1.0, classes=[0],
                             num_classes=45, kt_bytes=0, sent_bytes=0, exchanges=[],
                             encounters=[], next_cell="0_0")

    def attacks(s: zenoh.Session, run: str) -> list[bytes]:
        for t in range(0, 25):
            report.t = t
            # 1. A robot that is not there: on its own made-up key (the hub drops it), and
            #    on the outsider's own key, as itself and as someone else (robots refuse it).
            _put(s, f"fleet/{run}/zz-outsider/report", report, run, "zz-outsider", t)
            _put(s, f"fleet/{run}/outsider/report", report, run, "zz-outsider", t)
            _put(s, f"fleet/{run}/outsider/report", report, run, "outsider", t)
        # 2. A tick from the future, as the clock (the hub drops it).
        tick = lv.Tick(t=50000, t_s=250000.0, roster=["r00"], cells=["new"], last=False)
        _put(s, f"fleet/{run}/clock/clock", tick, run, "clock", 50000)
        # 4. A shutdown of a robot, claiming to be the supervisor (the hub drops the query).
        return _shutdown(s, run, "r00")

    res, attacker = _attacked(path, tmp_path / "attacked", env, attacks)
    assert attacker.replies == []  # no robot ever answered a shutdown
    assert res["status"] == "ok" and res["failures"] == []
    ids = sorted(r["id"] for r in res["robots"])
    assert ids == sorted(r["id"] for r in clean_res["robots"]) and "zz-outsider" not in ids
    assert [r["id"] for r in res["living"]["robots"]] == \
        [r["id"] for r in clean_res["living"]["robots"]]

    def numbers(r: dict) -> list:
        # sent_bytes is a snapshot of a counter that answers served on transport threads
        # also move, so mid-run it depends on timing (seen once under load); its final
        # value is compared below.
        return [{k: v for k, v in row.items() if k != "sent_bytes"}
                for row in r["living"]["timeline"]]

    assert numbers(res) == numbers(clean_res)  # the same fleet, tick by tick
    assert res["living"]["timeline"][-1]["sent_bytes"] == \
        clean_res["living"]["timeline"][-1]["sent_bytes"]
    assert res["living"]["counts"] == clean_res["living"]["counts"]
    why = _rejected(res)  # the forged reports on the outsider's key reached the clock
    assert why.get("sender is not the key's robot", 0) > 0, why
    assert why.get("sender is not a member of the run", 0) > 0, why
    assert _rejected(clean_res) == {}


def test_a_dsi_fleet_sums_no_forged_statistics(tmp_path):
    path = tmp_path / "redteam-dsi.toml"
    path.write_text(DSI.format(name="redteam-dsi"))
    env = {**os.environ, "FLEET_SECRET": "red-team-" + secrets.token_hex(8)}
    clean = run_fleet("up", str(path), "--out", str(tmp_path / "clean"), "--quiet", env=env)
    assert clean.returncode == 0, clean.stderr[-3000:]
    clean_res = json.loads((tmp_path / "clean" / "results.json").read_text())
    # 3. A recorded stats.dense of another run (the golden DSI recording).
    rec = load(ROOT / "recordings" / "golden" / "dsi_small.mcap")
    recorded = next(m for m in rec.messages if b"stats.dense" in m.data[:40])
    _, body = decode(recorded.data, max_bytes=len(recorded.data))

    def attacks(s: zenoh.Session, run: str) -> list[bytes]:
        forged = encode(body, run=run, src="dsi0", dst="everyone", seq=777, stage=1,
                        t=time.time_ns())
        s.put(f"fleet/{run}/dsi0/stats", forged)  # dsi0's key: the hub drops it
        s.put(f"fleet/{run}/outsider/stats", forged)  # the outsider's: the aggregator refuses
        got = [r.ok.payload.to_bytes() for r in s.get(f"fleet/{run}/aggregator/stats",
                                                        payload=forged, timeout=1)
               if r.ok is not None]  # an outsider may not hand statistics in: dropped
        return got + _shutdown(s, run, "aggregator")

    res, attacker = _attacked(path, tmp_path / "attacked", env, attacks)
    assert attacker.replies == []
    assert res["status"] == "ok" and res["dsi"]["w_equal"]
    for key in ("count_by_node", "sessions", "w_max_rel_diff"):
        assert res["dsi"][key] == clean_res["dsi"][key], key
    why = _rejected(res)
    assert why.get("sender is not the key's robot", 0) > 0, why
    assert _rejected(clean_res) == {}
