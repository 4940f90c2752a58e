"""Each identity is itself on the bus: credentials derived per identity, and a real hub whose
access control lets an identity write only its own keys, supervisors alone query control, and
outsiders only read and query (in-process Zenoh sessions on loopback)."""

from __future__ import annotations

import time

import pytest
import zenoh

from bus_sim.identity import (
    CREDENTIAL_ENV,
    HUB,
    OUTSIDER,
    SECRET_ENV,
    Credentials,
    FleetSecret,
    Role,
    access_control,
    own_credentials,
    user_dictionary,
)
from bus_sim.zenoh_config import free_port, hub_config, robot_config
from protocol import keys

IDS = {"r00": Role.ROBOT, "r01": Role.ROBOT, "clock": Role.SUPERVISOR,
       OUTSIDER: Role.OUTSIDER, HUB: Role.HUB}
ROBOT_QUERIES = [e for e in keys.ENDPOINTS if e != keys.CONTROL]
OUTSIDER_QUERIES = [e for e in ROBOT_QUERIES if e != keys.STATS]


def test_credentials_are_per_identity_and_one_way():
    s = FleetSecret("the-secret")
    a, b = s.credentials("r00"), s.credentials("r01")
    assert a.user == "r00" and b.user == "r01" and a.password != b.password
    assert s.credentials("r00") == a  # deterministic: every hub derives the same
    assert FleetSecret("another").credentials("r00") != a
    assert "the-secret" not in repr(s) and a.password not in repr(a)


def test_a_process_holds_its_own_credential_only():
    s = FleetSecret("x")
    mine = s.credentials("r00")
    assert own_credentials("r00", mine.env()) == mine
    with pytest.raises(ValueError, match="'r00''s credential, not 'r01''s"):
        own_credentials("r01", mine.env())
    assert own_credentials("r01", {SECRET_ENV: "x"}) == s.credentials("r01")
    assert own_credentials("r01", {}) is None
    with pytest.raises(ValueError):
        Credentials.parse("no-colon")
    assert CREDENTIAL_ENV in mine.env() and SECRET_ENV not in mine.env()


@pytest.fixture
def hub():
    secret = FleetSecret.random()
    port = free_port()
    with user_dictionary(secret, IDS) as users:
        router = zenoh.open(hub_config(port, dictionary_file=users,
                                       acl=access_control(IDS, ROBOT_QUERIES, OUTSIDER_QUERIES)))
    sessions: list[zenoh.Session] = []

    def join(identity: str, creds: Credentials | None = None) -> zenoh.Session:
        cfg = robot_config(f"tcp/127.0.0.1:{port}", creds or secret.credentials(identity))
        cfg.insert_json5("connect/timeout_ms", "3000")
        s = zenoh.open(cfg)
        sessions.append(s)
        return s

    yield join
    for s in sessions:
        s.close()
    router.close()


def _heard(listener: zenoh.Session, act, key_pattern: str = "fleet/run/**") -> list[str]:
    got: list[str] = []
    sub = listener.declare_subscriber(key_pattern, lambda s: got.append(str(s.key_expr)))
    time.sleep(0.3)
    act()
    time.sleep(0.5)
    sub.undeclare()
    return got


def test_an_identity_writes_only_its_own_keys(hub):
    r00, r01, outsider, clock = hub("r00"), hub("r01"), hub(OUTSIDER), hub("clock")
    got = _heard(r01, lambda: (r00.put("fleet/run/r00/report", b"own"),
                               r00.put("fleet/run/r01/report", b"forged as r01"),
                               r00.put("fleet/run/clock/clock", b"a forged tick"),
                               outsider.put("fleet/run/outsider/report", b"outsider"),
                               outsider.put("fleet/run/r00/report", b"outsider as r00"),
                               clock.put("fleet/run/clock/clock", b"the tick")))
    # The outsider may speak under its own name only (robots refuse what it says there).
    assert sorted(got) == ["fleet/run/clock/clock", "fleet/run/outsider/report",
                           "fleet/run/r00/report"]


def test_only_a_supervisor_queries_control_and_outsiders_cannot_serve(hub):
    r00, r01, outsider, clock = hub("r00"), hub("r01"), hub(OUTSIDER), hub("clock")
    for endpoint in (keys.CONTROL, keys.STATUS):
        r00.declare_queryable(f"fleet/run/r00/{endpoint}",
                              lambda q: q.reply(q.key_expr, b"answered"))
    outsider.declare_queryable("fleet/run/r00/classes", lambda q: q.reply(q.key_expr, b"fake"))
    time.sleep(0.3)

    def answers(s: zenoh.Session, key: str) -> list[bytes]:
        return [r.ok.payload.to_bytes() for r in s.get(key, timeout=2) if r.ok is not None]

    assert answers(clock, "fleet/run/r00/control") == [b"answered"]
    assert answers(r01, "fleet/run/r00/control") == []
    assert answers(outsider, "fleet/run/r00/control") == []
    assert answers(outsider, "fleet/run/r00/status") == [b"answered"]  # outsiders may query
    assert answers(r01, "fleet/run/r00/classes") == []  # the outsider's queryable is refused


def test_a_wrong_or_foreign_credential_cannot_connect(hub):
    with pytest.raises(zenoh.ZError):
        hub("r00", Credentials("r00", "guessed"))
    with pytest.raises(zenoh.ZError):
        hub("r00", FleetSecret("another fleet").credentials("r00"))
