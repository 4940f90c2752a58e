"""Only the fleet's identities reach the bus: a real process without a credential, or with a
wrong one, cannot connect to the hub at all; one with the outsider's credential may query a
teacher but not its control endpoint."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time

from agents.config import LearningConfig, RobotConfig
from agents.teacher import TeacherRobot
from bus_sim.identity import SECRET_ENV, Credentials, own_credentials
from bus_sim.zenoh_bus import ZenohBus
from fleet.deploy.hub import open_hub
from protocol import keys
from protocol import messages as m
from recordings.ledger import Ledger

OUTSIDER = textwrap.dedent("""
    import sys, time, msgpack, zenoh
    from bus_sim.identity import Credentials, own_credentials
    from bus_sim.zenoh_config import robot_config
    hub, mode, endpoint, kind = sys.argv[1:5]
    creds = {"none": None, "wrong": Credentials("teacher1", "not-its-password"),
             "outsider": own_credentials("outsider")}[mode]
    cfg = robot_config(hub, creds)
    cfg.insert_json5("connect/timeout_ms", "2000")
    try:
        s = zenoh.open(cfg)
    except Exception as e:
        print("REFUSED")
        sys.exit(0)
    req = [1, kind, "acl", "supervisor", "teacher1", 0, 0, time.time_ns(),
           {"reason": "an outsider's"} if kind == "control.shutdown" else {}]
    got = [r for r in s.get(f"fleet/acl/teacher1/{endpoint}", payload=msgpack.packb(req),
                            timeout=5) if r.ok is not None]
    print("ANSWERED" if got else "NO-ANSWER")
    s.close()
""")


def _outsider(hub: str, mode: str, env: dict[str, str], endpoint: str = "classes",
              kind: str = "classes.query") -> str:
    proc = subprocess.run([sys.executable, "-c", OUTSIDER, hub, mode, endpoint, kind],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.strip().splitlines()[-1]


def test_outsider_cannot_connect_member_can(tmp_path, monkeypatch):
    import os

    monkeypatch.setenv(SECRET_ENV, "a-test-secret-" + os.urandom(4).hex())
    gate = open_hub("acl", "supervisor", tmp_path)
    cfg = RobotConfig(run="acl", robot="teacher1", role="teacher", index=1, hub=gate.endpoint,
                      out_dir=str(tmp_path), seed=0, session="2012-02-12",
                      learning=LearningConfig(hidden=16))
    bus = ZenohBus("acl", "teacher1", Ledger("teacher1", "acl", tmp_path), hub=gate.endpoint,
                   credentials=own_credentials("teacher1"))
    robot = TeacherRobot(cfg, bus)
    thread = threading.Thread(target=robot.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until the teacher serves (member path)
            try:
                gate.bus.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=2)
                break
            except Exception:  # noqa: BLE001 - not ready yet
                time.sleep(0.3)
        env = dict(os.environ)
        assert _outsider(gate.endpoint, "none", {k: v for k, v in env.items()
                                                 if k != SECRET_ENV}) == "REFUSED"
        assert _outsider(gate.endpoint, "wrong", env) == "REFUSED"
        assert _outsider(gate.endpoint, "outsider", env) == "ANSWERED"  # positive control
        # Claiming to be the supervisor does not open control to the outsider's credential:
        # the hub drops the query, so the teacher never sees it and keeps serving.
        assert _outsider(gate.endpoint, "outsider", env, "control",
                         "control.shutdown") == "NO-ANSWER"
        assert thread.is_alive()
        gate.bus.request("teacher1", keys.CONTROL, m.Shutdown(reason="done"), timeout=5)
        thread.join(10)
    finally:
        bus.close()
        gate.bus.close()


def test_credential_repr_hides_the_password():
    c = Credentials("teacher1", "hunter2")
    assert "hunter2" not in repr(c) and "hunter2" not in str(c)
