"""Hub and client configs beyond loopback (endpoints, TLS), certificates, outside traffic kept
apart from the books, and a second robot refused on a live id — in-process, over loopback."""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh
from cryptography import x509
from mcap.reader import make_reader

from agents.config import LearningConfig, RobotConfig
from agents.robot import IdInUse, Robot
from agents.teacher import TeacherRobot
from bus_sim.identity import HUB, OUTSIDER, Credentials, FleetSecret, Role, user_dictionary
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import free_port
from bus_sim.zenoh_mesh import (
    EndpointError,
    check_connect,
    check_listen,
    client_config,
    open_session,
    router_config,
)
from fleet.deploy.certs import hub_certificate
from protocol import keys
from protocol import messages as m
from protocol.status import StatusQuery, StatusReply
from recordings.ledger import Ledger

SECRET = FleetSecret("mesh-test-secret")
IDS = {HUB: Role.HUB, "teacher1": Role.ROBOT, OUTSIDER: Role.OUTSIDER}
CREDS = SECRET.credentials("teacher1")  # a client's
HUB_CREDS = SECRET.credentials(HUB)  # what a hub proves to the hubs it meshes with


def test_endpoints_are_explicit_and_never_wildcards():
    assert check_listen("tcp/198.18.0.1:7447") == "tcp/198.18.0.1:7447"
    assert check_connect("tls/hub-a.example:7447") == "tls/hub-a.example:7447"
    picked = check_listen("tcp/127.0.0.1:0")  # a real port, since zenoh would not say
    assert picked.startswith("tcp/127.0.0.1:") and not picked.endswith(":0")
    for bad, words in [("tcp/0.0.0.0:7447", "every interface"),
                       ("tcp/[::]:7447", "every interface"), ("udp/127.0.0.1:1", "tcp/"),
                       ("tcp/127.0.0.1", "tcp/ADDRESS:PORT"), ("tcp/1.2.3.4:70000", "65535")]:
        with pytest.raises(EndpointError, match=words):
            check_listen(bad)
    with pytest.raises(EndpointError, match="port 0"):
        check_connect("tcp/127.0.0.1:0")
    with pytest.raises(EndpointError, match="TLS files"):
        client_config("tls/127.0.0.1:7447", CREDS)


def _json(cfg: zenoh.Config, key: str) -> object:
    return json.loads(cfg.get_json(key))


def test_router_config_meshes_authenticates_and_scouts_nothing(tmp_path):
    tls = hub_certificate(tmp_path, ["127.0.0.1"])
    with user_dictionary(SECRET, IDS) as users:
        cfg = router_config(["tls/127.0.0.1:17447"], ["tls/127.0.0.1:17448"], HUB_CREDS, users,
                            tls)
    assert _json(cfg, "mode") == "router"
    assert _json(cfg, "scouting/multicast/enabled") is False
    assert _json(cfg, "listen/endpoints") == ["tls/127.0.0.1:17447"]
    assert _json(cfg, "connect/endpoints") == ["tls/127.0.0.1:17448"]
    assert _json(cfg, "transport/auth/usrpwd/user") == HUB
    assert _json(cfg, "transport/link/tls/listen_certificate") == tls.cert
    assert not list(tmp_path.glob("fleet-auth-*"))  # the dictionary is gone after start-up


def test_hub_certificates_share_one_ca_and_name_their_addresses(tmp_path):
    a = hub_certificate(tmp_path, ["198.18.0.1", "hub-a"])
    b = hub_certificate(tmp_path, ["198.18.1.2"])
    assert a.ca == b.ca and a.cert != b.cert
    assert (tmp_path / "ca.key").stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "ca.key").stat().st_mode & 0o077 == 0
    leaf = x509.load_pem_x509_certificate(open(a.cert, "rb").read())
    ca = x509.load_pem_x509_certificate(open(a.ca, "rb").read())
    san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["198.18.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["hub-a"]
    leaf.verify_directly_issued_by(ca)


def test_tls_hub_admits_only_clients_that_trust_it_and_hold_the_credential(tmp_path):
    tls = hub_certificate(tmp_path / "certs", ["127.0.0.1"])
    other = hub_certificate(tmp_path / "other", ["127.0.0.1"])  # another fleet's CA
    ep = f"tls/127.0.0.1:{free_port()}"
    with user_dictionary(SECRET, IDS) as users:
        hub = zenoh.open(router_config([ep], [], HUB_CREDS, users, tls))
    try:
        ok = open_session(client_config(ep, CREDS, tls_ca=tls.ca, timeout_ms=3000), "ok")
        ok.close()
        for creds, ca in [(CREDS, other.ca), (Credentials("teacher1", "wrong"), tls.ca)]:
            with pytest.raises(ConnectionError, match="Unable to connect"):
                open_session(client_config(ep, creds, tls_ca=ca, timeout_ms=1500), "refused")
    finally:
        hub.close()


def _teacher_cfg(tmp_path, hub: str = "", members: list[str] | None = None) -> RobotConfig:
    return RobotConfig(run="mesh", robot="teacher1", role="teacher", index=1, hub=hub,
                       out_dir=str(tmp_path), seed=0, session="2012-02-12",
                       learning=LearningConfig(hidden=16), members=members or [])


def test_outsiders_and_status_are_kept_apart_from_the_books(tmp_path):
    net = InboxNetwork()
    cfg = _teacher_cfg(tmp_path, members=["student0", "supervisor", "teacher1"])
    bus = InboxBus("mesh", "teacher1", Ledger("teacher1", "mesh", tmp_path), network=net)
    robot = TeacherRobot(cfg, bus)
    robot.setup()
    robot.register()
    member = InboxBus("mesh", "student0", Ledger("student0", "mesh", None), network=net)
    outsider = InboxBus("mesh", "stranger", Ledger("stranger", "mesh", None), network=net)
    stop = threading.Event()
    worker = threading.Thread(target=lambda: [bus.spin_once(0.05) for _ in iter(stop.is_set,
                                                                                True)])
    worker.start()
    try:
        e1, _ = member.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=10)
        e2, _ = outsider.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=10)
        e3, st = member.request("teacher1", keys.STATUS, StatusQuery(), timeout=10)
        e4, _ = member.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=10)
    finally:
        stop.set()
        worker.join()
    # The member's exchanges are the books: seq 0, 1 (the status reply was numbered apart).
    assert (e1.seq, e4.seq) == (0, 1) and (e2.seq, e3.seq) == (0, 1)
    assert isinstance(st, StatusReply) and (st.role, st.robot, st.plan) == (
        "teacher", "teacher1", cfg.plan_digest())
    led = bus.ledger
    assert led.received["messages"] == led.sent["messages"] == 2
    assert led.outside == {"received": {"messages": 2, "bytes": led.outside["received"]["bytes"]},
                           "sent": {"messages": 2, "bytes": led.outside["sent"]["bytes"]}}
    bus.close()
    with open(tmp_path / "teacher1.mcap", "rb") as fh:  # only the member's two answers
        logged = [msg.sequence for _, _, msg in make_reader(fh).iter_messages()]
    assert logged == [0, 1]


def test_a_second_robot_on_a_live_id_is_refused_and_the_first_keeps_serving(hub, tmp_path):
    first = ZenohBus("mesh", "teacher1", Ledger("teacher1", "mesh", None), hub=hub)
    first.serve(keys.CONTROL, lambda env, body: m.Ack(), {m.SHUTDOWN})
    first.declare_alive()
    ask = ZenohBus("mesh", "supervisor", Ledger("supervisor", "mesh", None), hub=hub)
    second_bus = ZenohBus("mesh", "teacher1", Ledger("teacher1", "mesh", None), hub=hub)
    try:
        deadline = time.monotonic() + 10
        while not second_bus.peer_alive("teacher1") and time.monotonic() < deadline:
            time.sleep(0.05)
        second = Robot(_teacher_cfg(tmp_path, hub), second_bus)
        with pytest.raises(IdInUse, match="teacher1 already serves run mesh"):
            second.run()  # refused before its set-up, so before serving anything
        assert second_bus.served_endpoints() == []
        threading.Thread(target=lambda: first.spin_once(5), daemon=True).start()
        _, reply = ask.request("teacher1", keys.CONTROL, m.Shutdown(reason="x"), timeout=10)
        assert isinstance(reply, m.Ack)
    finally:
        for b in (second_bus, ask, first):
            b.close()


def _router(listen: str, connect: list[str], creds: Credentials) -> zenoh.Session:
    with user_dictionary(SECRET, IDS) as users:
        return zenoh.open(router_config([listen], connect, creds, users))


def test_hubs_mesh_only_with_the_fleet_credential(tmp_path):
    a_ep = f"tcp/127.0.0.1:{free_port()}"
    a = _router(a_ep, [], HUB_CREDS)
    q = a.declare_queryable("fleet/m/t/classes", lambda q: q.reply("fleet/m/t/classes", b"A"))
    hubs = [a]
    try:
        answers = {}
        for name, creds in (("member", HUB_CREDS), ("intruder", Credentials(HUB, "wrong"))):
            ep = f"tcp/127.0.0.1:{free_port()}"
            # The hub admits its own clients (same dictionary), but proves `creds` to hub A.
            hubs.append(_router(ep, [a_ep], creds))
            c = open_session(client_config(ep, CREDS, timeout_ms=3000), name)
            deadline, got = time.monotonic() + 5, []
            while not got and time.monotonic() < deadline:
                got = [r.ok.payload.to_bytes() for r in c.get("fleet/m/t/classes", timeout=1)
                       if r.ok is not None]
            answers[name] = got
            c.close()
        assert answers == {"member": [b"A"], "intruder": []}
    finally:
        q.undeclare()
        for h in hubs:
            h.close()


def test_status_is_answered_while_the_robot_is_busy(tmp_path):
    from fleet.deploy.client import HubClient

    hub = f"tcp/127.0.0.1:{free_port()}"
    router = _router(hub, [], HUB_CREDS)
    bus = ZenohBus("mesh", "teacher1", Ledger("teacher1", "mesh", None),
                   config=client_config(hub, CREDS))
    robot = Robot(_teacher_cfg(tmp_path, hub), bus)
    robot.register()
    bus.declare_alive()  # and nobody spins its inbox: the robot is "busy"
    try:
        with HubClient(hub, SECRET.credentials(OUTSIDER), ident="fleet-status") as c:
            deadline = time.monotonic() + 10
            while not c.alive("mesh") and time.monotonic() < deadline:
                time.sleep(0.05)
            (alive,) = c.robots("mesh")
            assert alive.status is not None and alive.status.role == "teacher"
            assert "status" in alive.status.endpoints and alive.status.service is False
            with pytest.raises(TimeoutError):  # while a real request waits in its inbox
                c.ask("mesh", "teacher1", keys.CONTROL, m.Shutdown(reason="x"), timeout=1)
    finally:
        bus.close()
        router.close()
