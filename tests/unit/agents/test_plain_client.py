"""A third-party client with plain zenoh + msgpack, as docs/protocol.md describes, talks to a
real teacher robot."""

from __future__ import annotations

import threading
import time

import msgpack
import zenoh

from agents.config import LearningConfig, RobotConfig
from agents.teacher import TeacherRobot
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import robot_config
from protocol import keys, pseudo
from recordings.ledger import Ledger


def test_plain_msgpack_client_gets_pseudo_samples(hub, tmp_path):
    cfg = RobotConfig(run="doc", robot="teacher1", role="teacher", index=1, hub=hub,
                      out_dir=str(tmp_path), seed=0, session="2012-02-12",
                      learning=LearningConfig(hidden=32))
    bus = ZenohBus("doc", "teacher1", Ledger("teacher1", "doc", tmp_path), hub=hub)
    robot = TeacherRobot(cfg, bus)
    thread = threading.Thread(target=robot.run, daemon=True)
    thread.start()
    try:
        with zenoh.open(robot_config(hub)) as s:
            key = "fleet/doc/teacher1/program"
            req = [1, "program.query", "doc", "my-student", "teacher1", 0, 1, time.time_ns(),
                   {"request": {"strategy": "rr", "n": 3, "seed": 1}, "x_dense": "f16",
                    "p_enc": "f16", "p_k": 10}]
            deadline = time.monotonic() + 60
            replies = []
            while not replies and time.monotonic() < deadline:  # until the teacher serves
                replies = [r for r in s.get(key, payload=msgpack.packb(req), timeout=10)
                           if r.ok is not None]
                time.sleep(0.2)
            assert replies, "teacher never answered"
            v, kind, run, src, dst, seq, stage, t, body = msgpack.unpackb(
                replies[0].ok.payload.to_bytes(), strict_map_key=False)
            assert (v, kind, run, src, dst, stage) == (1, "program.pseudo", "doc", "teacher1",
                                                       "my-student", 1)
            assert len(body["classes"]) == 10
            x, P = pseudo.decode_pseudo(pseudo.PseudoBlock(**body["pseudo"]["khot"]))
            assert x.shape == (30, 10) and P.shape == (30, body["pseudo"]["C"])
            assert body["pseudo"]["khot_counts"] == [3] * 10
            def control(src: str) -> list:
                bye = [1, "control.shutdown", "doc", src, "teacher1", 1, 1, 0,
                       {"reason": "done"}]
                got = list(s.get(keys.key("doc", "teacher1", keys.CONTROL),
                                 payload=msgpack.packb(bye), timeout=10))
                return msgpack.unpackb(got[0].ok.payload.to_bytes())

            # Control is the supervisors' (on this bare hub only the teacher can say so).
            refused = control("my-student")
            assert refused[1] == "error" and refused[8]["code"] == "forbidden"
            assert thread.is_alive()
            assert control("supervisor")[1] == "ack"
        thread.join(10)
        assert not thread.is_alive()
    finally:
        bus.close()
