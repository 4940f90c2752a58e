"""A plain zenoh subscriber, written from docs/protocol.md alone, on a `fleet hub`, watching a DSI
fleet that `fleet up --connect` drives there: it receives every statistics publication (dense
increments in 1 MiB chunks, which it reassembles and checks itself) and every receipt, sees no
raw feature message (`allow_raw = false`), sums the increments itself and gets the aggregator's
W from them; and the run's own check says the fleet's W is the centralised W.

On purpose this file imports no project module: only zenoh, msgpack, numpy and the standard
library (the fleet runs as `fleet` commands, in processes of their own);
its client comes from tests/helpers/plain_zenoh.py, which imports zenoh alone.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
import zlib

import msgpack
import numpy as np
import pytest
import zenoh

from tests.helpers.plain_zenoh import client, credential, free_port, kill_leftovers

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]

NODES, SESSIONS = 2, 3
SCENARIO = f"""name = "hub-sub"
seed = 0
mode = "dsi"

[dsi]
nodes = {NODES}
topology = "star"
sessions = {SESSIONS}
train_per_session = 50
test_per_session = 10
allow_raw = false

[world]
descriptor_dim = 512
"""


def fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli.main", *args]


class Watcher:
    """Every publication on fleet/<run>/*/stats, with dense chunks reassembled per the docs:
    words triangle(R) ‖ Q ‖ yy (float64), chunk `index` of `total` at word `offset`, crc32 of
    its data, blake2b-128 of `dense|msg|dim|classes|count` and every word in order."""

    def __init__(self) -> None:
        self.kinds: list[tuple[str, str]] = []  # (kind, sender) of every sample
        self.parts: dict[tuple[str, int], dict[int, dict]] = {}
        self.messages: dict[tuple[str, int], dict] = {}  # (sender, seq) -> whole dense body
        self.receipts: list[dict] = []
        self.lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        env = msgpack.unpackb(sample.payload.to_bytes(), strict_map_key=False)
        v, kind, _run, src, dst, _seq, _stage, _t, body = env
        assert v == 1 and dst == "everyone", env[:8]
        with self.lock:
            self.kinds.append((kind, src))
            if kind == "stats.receipt":
                self.receipts.append(body)
            elif kind == "stats.dense":
                self.messages[(src, body["seq"])] = self._words(body)
            elif kind == "stats.dense.chunk":
                assert f"{zlib.crc32(body['data']):08x}" == body["crc"]
                got = self.parts.setdefault((src, body["msg"]), {})
                got[body["index"]] = body
                if len(got) == body["total"]:
                    self.messages[(src, body["msg"])] = self._join(got)

    @staticmethod
    def _words(b: dict) -> dict:
        return {**b, "words": np.frombuffer(b["R"] + b["Q"] + b["yy"], "<f8")}

    @staticmethod
    def _join(parts: dict[int, dict]) -> dict:
        first = parts[0]
        D, C = first["dim"], first["classes"]
        words = np.empty(D * (D + 1) // 2 + D * C + C, "<f8")
        h = hashlib.blake2b(digest_size=16)
        h.update(f"dense|{first['msg']}|{D}|{C}|{first['count']}".encode())
        end = 0
        for i in range(first["total"]):
            p = parts[i]
            assert p["offset"] == end and p["digest"] == first["digest"]
            chunk = np.frombuffer(p["data"], "<f8")
            words[end:end + chunk.size] = chunk
            end += chunk.size
            h.update(p["data"])
        assert end == words.size and h.hexdigest() == first["digest"]
        return {"seq": first["msg"], "dim": D, "classes": C, "count": first["count"],
                "words": words}


def solve(messages: list[dict], lam: float) -> tuple[np.ndarray, int]:
    """W = (R + lam I)^-1 Q from the summed increments (docs/protocol.md, `model.reply`)."""
    D, C = messages[0]["dim"], messages[0]["classes"]
    t = D * (D + 1) // 2
    total = np.sum([m["words"] for m in messages], axis=0)
    R = np.zeros((D, D))
    R[np.triu_indices(D)] = total[:t]  # the upper triangle, row by row
    R = R + np.triu(R, 1).T
    Q = total[t:t + D * C].reshape(D, C)
    return np.linalg.solve(R + lam * np.eye(D), Q), sum(m["count"] for m in messages)


def ask_model(s: zenoh.Session, run: str) -> dict | None:
    """The aggregator's model.reply body, or None if no aggregator answered (not, or no longer,
    serving)."""
    env = [1, "model.query", run, "plain-watcher", "aggregator", 0, 0, time.time_ns(), {}]
    replies = [r for r in s.get(f"fleet/{run}/aggregator/model", payload=msgpack.packb(env),
                                timeout=5) if r.ok is not None]
    if not replies:
        return None
    assert len(replies) == 1
    reply = msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)
    assert reply[1] == "model.reply", reply[8]
    return reply[8]


def test_a_plain_subscriber_on_fleet_hub_sees_the_statistics_of_fleet_up_connect(tmp_path):
    secret = "dsi-watch-" + secrets.token_hex(8)
    env = {**os.environ, "FLEET_SECRET": secret}
    run = "hubsub-" + secrets.token_hex(4)
    hub = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "hub-sub.toml").write_text(SCENARIO)
    procs: list[subprocess.Popen] = []
    w = Watcher()
    try:
        hub_proc = subprocess.Popen(fleet("hub", "--listen", hub), env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(hub_proc)
        assert hub in hub_proc.stdout.readline()
        with client(hub, credential("outsider", env)) as s:
            s.declare_subscriber(f"fleet/{run}/*/stats", w.on_sample)
            up = subprocess.Popen(
                fleet("up", str(tmp_path / "hub-sub.toml"), "--connect", hub, "--run-id", run,
                      "--out", str(tmp_path / "run"), "--quiet"),
                env=env, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"))
            procs.append(up)
            deadline = time.monotonic() + 240
            while len(w.receipts) < SESSIONS:  # one receipt per session
                assert up.poll() is None, (tmp_path / "up.err").read_text()[-3000:]
                assert time.monotonic() < deadline, "no receipts for every session"
                time.sleep(0.01)
            # Ask at once and again until the model holds every session: the aggregator serves
            # while the nodes evaluate, then the fleet shuts down (a small run ends quickly).
            model = None
            while up.poll() is None and time.monotonic() < deadline:
                model = ask_model(s, run)
                if model is not None and model["messages"] == SESSIONS:
                    break
            assert model is not None and model["messages"] == SESSIONS, (
                "the aggregator never served a model of every session before the fleet ended")
            assert up.wait(timeout=180) == 0, (tmp_path / "up.err").read_text()[-3000:]
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        kill_leftovers(procs)
    # Every session's increment, in 1 MiB chunks, and a receipt for each; no raw message.
    kinds = {k for k, _ in w.kinds}
    assert kinds == {"stats.dense.chunk", "stats.receipt"}, kinds
    assert not any(k.startswith("stats.raw") for k in kinds)
    assert all(r["accepted"] and r["error"] == "" for r in w.receipts)
    msgs = [w.messages[k] for k in sorted(w.messages)]
    assert len(msgs) == SESSIONS and all(m["count"] >= 2 for m in msgs)
    # The subscriber's own sum of the publications gives the aggregator's W ...
    W_sub, count = solve(msgs, model["lam"])
    W_agg = np.frombuffer(model["W"], "<f8").reshape(model["dim"], model["classes"])
    assert count == model["count"] and model["messages"] == SESSIONS
    assert np.abs(W_sub - W_agg).max() <= 1e-12 * np.abs(W_agg).max()
    # ... and the run says the fleet's W is the centralised W (<= 1e-12 relative).
    d = json.loads((tmp_path / "run" / "results.json").read_text())["dsi"]
    assert d["w_equal"] and d["w_max_rel_diff"] <= 1e-12 and d["pooled_count"] == count
