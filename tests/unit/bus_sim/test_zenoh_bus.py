"""The Zenoh bus in one process: request/serve, typed errors, ledger counts, run isolation."""

from __future__ import annotations

import threading

import msgpack
import numpy as np
import pytest
import zenoh

from bus_sim.bus import BusUnavailable, RemoteError
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import robot_config
from protocol import PROTOCOL_VERSION, ccl, keys, pseudo
from protocol import messages as m
from protocol.envelope import decode
from recordings.ledger import Ledger
from recordings.mcap_io import read_messages
from tests.helpers.plain_zenoh import wait_until_served


class Server:
    """A bus serving `classes` and `cpm` on a background thread, like a teacher."""

    def __init__(self, bus: ZenohBus) -> None:
        self.bus = bus
        self.calls = 0
        bus.serve(keys.CLASSES, self.classes, {m.CLASSES_QUERY})
        bus.serve(keys.CPM, self.cpm, {ccl.CPM_QUERY})
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def classes(self, env, body):
        self.calls += 1
        return m.ClassesReply(classes=[1, 2, 3], num_classes=10)

    def cpm(self, env, body):
        self.calls += 1
        x = pseudo.decode_queries(body.queries)
        p = np.full((x.shape[0], 10), 0.1, dtype=np.float32)
        return ccl.CpmReply(classes=[1, 2, 3],
                            cpms=pseudo.encode_cpms(p, num_classes=10, p_enc="f16"))

    def _loop(self):
        while not self._stop.is_set():
            self.bus.spin_once(0.05)

    def stop(self):
        self._stop.set()
        self._thread.join()


@pytest.fixture
def pair(hub, tmp_path):
    a = ZenohBus("run1", "student0", Ledger("student0", "run1", tmp_path), hub=hub)
    b = ZenohBus("run1", "teacher1", Ledger("teacher1", "run1", tmp_path), hub=hub)
    server = Server(b)
    for endpoint in (keys.CLASSES, keys.CPM):  # declared and known to the hub before we ask
        wait_until_served(a.session, keys.key("run1", "teacher1", endpoint))
    yield a, b, server
    server.stop()
    a.close()
    b.close()


def test_request_reply_and_ledger_equality(pair, tmp_path):
    a, b, server = pair
    _, reply = a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=5)
    assert reply.classes == [1, 2, 3]
    a.stage = 1
    x = np.random.default_rng(0).random((5, 10)).astype(np.float32)
    q = pseudo.encode_queries(x, num_classes=10, x_enc="f16")
    env, reply = a.request("teacher1", keys.CPM, ccl.CpmQuery(queries=q, p_enc="f16", p_k=10),
                           timeout=5)
    assert env.stage == 1 and pseudo.decode_cpms(reply.cpms).shape == (5, 10)
    server.stop()
    a.close()
    b.close()
    sa, sb = a.ledger.summary(), b.ledger.summary()
    assert sa["sent"] == sb["received"] and sb["sent"] == sa["received"]
    assert sa["sent"]["messages"] == 2 and sb["sent"]["messages"] == 2
    assert sa["by_stage"]["1"]["sent_messages"] == 1
    # The MCAP logs hold exactly the bytes that were counted.
    for robot, summ in (("student0", sa), ("teacher1", sb)):
        msgs, meta, complete = read_messages(tmp_path / f"{robot}.mcap")
        assert complete and meta["robot"]["id"] == robot
        assert sum(len(r.data) for r in msgs) == summ["sent"]["bytes"]
        assert [decode(r.data)[0].seq for r in msgs] == list(range(len(msgs)))


def test_malformed_query_from_raw_zenoh_gets_typed_error_and_no_state_change(pair, hub):
    a, b, server = pair
    with zenoh.open(robot_config(hub)) as raw:
        key = keys.key("run1", "teacher1", keys.CPM)
        bad = [b"junk",
               msgpack.packb([PROTOCOL_VERSION + 5, "cpm.query", "run1", "x", "teacher1", 0, 0,
                              0, {}]),
               msgpack.packb([PROTOCOL_VERSION, "cpm.query", "run1", "x", "teacher1", 0, 0, 0,
                              {"queries": {"n": 1, "C": 10, "k": 0, "x_enc": "f16"}}]),
               msgpack.packb([PROTOCOL_VERSION, "classes.query", "run1", "x", "teacher1", 0,
                              0, 0, {}])]
        codes = []
        for payload in bad:
            replies = list(raw.get(key, payload=payload, timeout=5))
            assert len(replies) == 1 and replies[0].ok is not None
            env, body = decode(replies[0].ok.payload.to_bytes())
            assert env.kind == m.ERROR
            codes.append(body.code)
    assert codes == ["malformed", "bad_version", "invalid_body", "unexpected_kind"]
    assert server.calls == 0
    assert b.ledger.summary()["rejected"]["messages"] == 4


def test_remote_error_and_unavailable(pair):
    a, _, _ = pair
    with pytest.raises(RemoteError) as ei:
        a.request("teacher1", keys.CPM, m.ClassesQuery(), timeout=5)
    assert ei.value.code == "unexpected_kind"
    with pytest.raises(BusUnavailable):
        a.request("teacher9", keys.CPM, m.ClassesQuery(), timeout=0.5)


def test_other_run_cannot_reach_this_run(pair, hub, tmp_path):
    stranger = ZenohBus("run2", "student0", Ledger("student0", "run2", tmp_path / "r2"),
                        hub=hub)
    try:
        with pytest.raises(BusUnavailable):
            stranger.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=0.5)
    finally:
        stranger.close()


def test_liveliness_presence(hub, tmp_path):
    seen: list[tuple[str, bool]] = []
    got = threading.Event()
    watcher = ZenohBus("run1", "supervisor", Ledger("supervisor", "run1", None), hub=hub)

    def on_change(robot, alive):
        seen.append((robot, alive))
        got.set()

    watcher.watch_alive(on_change)
    robot = ZenohBus("run1", "teacher1", Ledger("teacher1", "run1", None), hub=hub)
    robot.declare_alive()
    assert got.wait(5)
    got.clear()
    robot.close()
    assert got.wait(5)
    watcher.close()
    assert seen == [("teacher1", True), ("teacher1", False)]
