"""Publish/subscribe on the Bus: every subscriber gets each publication once, in order, on its
own thread; every byte is counted by sender and receivers; a replay feeds publications back."""

from __future__ import annotations

import time

import pytest

from bus_sim.bus import Bus
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.replay_bus import ReplayBus, ReplayEnded
from bus_sim.zenoh_bus import ZenohBus
from protocol import keys
from protocol import messages as m
from recordings.ledger import Ledger
from recordings.mcap_io import iter_fleet, merge
from recordings.replay_script import Scripts

RUN = "ps"
# Any registered kind will do for the mechanism: shutdown bodies carry a free-text reason.
KIND = m.SHUTDOWN


def spin_until(buses: list[Bus], done, timeout: float = 5.0) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise AssertionError("publications did not arrive in time")
        for b in buses:
            b.spin_once(timeout=0.01)


def exchange(make, tmp_path) -> tuple[list, list, list[Bus]]:  # noqa: ANN001
    pub, sub_a, sub_b = (make(r, Ledger(r, RUN, tmp_path)) for r in ("clock", "r1", "r2"))
    got_a: list[tuple[str, int, str]] = []
    got_b: list[tuple[str, int, str]] = []
    sub_a.subscribe(keys.CONTROL, lambda env, body: got_a.append((env.src, env.seq, body.reason)),
                    {KIND})
    sub_b.subscribe(keys.CONTROL, lambda env, body: got_b.append((env.src, env.seq, body.reason)),
                    {KIND}, robot="clock")
    pub.subscribe(keys.CONTROL, lambda env, body: pytest.fail("own publication delivered"),
                  {KIND})
    time.sleep(0.3)  # let subscriptions propagate (Zenoh)
    for i in range(20):
        pub.publish(keys.CONTROL, m.Shutdown(reason=f"tick {i}"))
    spin_until([pub, sub_a, sub_b], lambda: len(got_a) == 20 and len(got_b) == 20)
    return got_a, got_b, [pub, sub_a, sub_b]


def check(got_a, got_b, buses) -> None:  # noqa: ANN001
    want = [("clock", i, f"tick {i}") for i in range(20)]
    assert got_a == want and got_b == want  # each once, in order
    pub, sub_a, sub_b = buses
    sent = pub.ledger.summary()["sent"]
    assert sent["messages"] == 20
    for s in (sub_a, sub_b):
        rec = s.ledger.summary()["received"]
        assert rec == {"messages": 20, "bytes": sent["bytes"]}
        assert s.ledger.inputs == [("clock", i) for i in range(20)]
    assert pub.ledger.summary()["received"]["messages"] == 0


def test_in_process_network(tmp_path):
    net = InboxNetwork()
    got_a, got_b, buses = exchange(lambda r, led: InboxBus(RUN, r, led, network=net), tmp_path)
    check(got_a, got_b, buses)
    for b in buses:
        b.close()


@pytest.mark.timeout(60)
def test_zenoh_hub(hub, tmp_path):
    got_a, got_b, buses = exchange(lambda r, led: ZenohBus(RUN, r, led, hub=hub), tmp_path)
    check(got_a, got_b, buses)
    for b in buses:
        b.close()


def test_a_replayed_subscriber_is_fed_its_recorded_publications(tmp_path):
    net = InboxNetwork()
    live = tmp_path / "live"
    got_a, got_b, buses = exchange(lambda r, led: InboxBus(RUN, r, led, network=net), live)
    for b in buses:
        b.close()
    merge(sorted(live.glob("*.mcap")), tmp_path / "fleet.mcap", {})
    from recordings.mcap_io import read_messages

    msgs, meta, _ = read_messages(tmp_path / "fleet.mcap")
    script = Scripts(msgs, meta).script("r1")
    assert len(script.inputs) == 20
    again: list[tuple[str, int, str]] = []
    bus = ReplayBus(RUN, "r1", Ledger("r1", RUN, tmp_path / "replay"), script)
    bus.subscribe(keys.CONTROL, lambda env, body: again.append((env.src, env.seq, body.reason)),
                  {KIND})
    with pytest.raises(ReplayEnded):
        while True:
            bus.spin_once()
    bus.close()
    assert again == got_a
    assert not list(iter_fleet(tmp_path / "replay" / "r1.mcap"))  # a subscriber sends nothing


# --- advanced publications: a cache, history for late joiners, recovery of missed samples ---

def _collect(bus: Bus, got: list, **kw) -> None:  # noqa: ANN003
    bus.subscribe(keys.CONTROL, lambda env, body: got.append(body.reason), {KIND}, **kw)


def test_in_process_late_joiner_gets_the_cache_and_a_lost_sample_is_recovered(tmp_path):
    net = InboxNetwork()
    pub, early, late, plain = (InboxBus(RUN, r, Ledger(r, RUN, tmp_path), network=net)
                               for r in ("clock", "early", "late", "plain"))
    got_early: list[str] = []
    got_plain: list[str] = []
    _collect(early, got_early, history=True, recovery=True)
    _collect(plain, got_plain)
    net.lose = lambda key, robot, n: robot in ("early", "plain") and n == 2  # one sample lost
    for i in range(5):
        pub.publish(keys.CONTROL, m.Shutdown(reason=f"tick {i}"), cache=3)
    got_late: list[str] = []
    _collect(late, got_late, history=True, recovery=True)  # joins after 5 publications
    spin_until([early, late, plain], lambda: len(got_early) == 5 and len(got_late) == 3)
    assert got_early == [f"tick {i}" for i in range(5)]  # 2 recovered when 3 revealed the gap
    assert got_plain == [f"tick {i}" for i in (0, 1, 3, 4)]  # a plain subscriber lost it
    assert got_late == ["tick 2", "tick 3", "tick 4"]  # the cache holds the last three
    net.lose = lambda key, robot, n: n == 5  # the last sample is lost: only a heartbeat tells
    pub.publish(keys.CONTROL, m.Shutdown(reason="tick 5"), cache=3)
    net.heartbeat()
    spin_until([early, late], lambda: got_early[-1] == got_late[-1] == "tick 5")
    assert early.missed == {} and late.missed == {}
    # Every delivery is counted by its receiver; the publisher logged each message once.
    assert pub.ledger.sent["messages"] == 6
    assert early.ledger.received["messages"] == 6 and late.ledger.received["messages"] == 4
    with pytest.raises(ValueError, match="cache of 3"):
        pub.publish(keys.CONTROL, m.Shutdown(reason="x"), cache=4)
    for b in (pub, early, late, plain):
        b.close()


def test_in_process_a_sample_gone_from_the_cache_is_counted_missed(tmp_path):
    net = InboxNetwork()
    pub, sub = (InboxBus(RUN, r, Ledger(r, RUN, tmp_path), network=net) for r in ("p", "s"))
    got: list[str] = []
    _collect(sub, got, recovery=True)
    net.lose = lambda key, robot, n: n in (0, 2)
    for i in range(5):  # a cache of one: a lost sample is gone once the next one is cached
        pub.publish(keys.CONTROL, m.Shutdown(reason=f"t{i}"), cache=1)
    spin_until([sub], lambda: len(got) == 3)
    assert got == ["t1", "t3", "t4"] and sub.missed == {"*/control": 2}
    pub.close()
    sub.close()


@pytest.mark.timeout(60)
def test_zenoh_late_joiner_recovers_from_the_publishers_cache_and_plain_clients_see_it(
        hub, tmp_path):
    import zenoh

    from bus_sim.zenoh_config import robot_config

    pub = ZenohBus(RUN, "clock", Ledger("clock", RUN, tmp_path), hub=hub)
    with zenoh.open(robot_config(hub)) as plain:  # not our code: a bare zenoh subscriber
        seen: list[bytes] = []
        plain.declare_subscriber(f"fleet/{RUN}/*/control", lambda s: seen.append(
            s.payload.to_bytes()))
        time.sleep(0.3)
        for i in range(4):
            pub.publish(keys.CONTROL, m.Shutdown(reason=f"tick {i}"), cache=10)
        late = ZenohBus(RUN, "late", Ledger("late", RUN, tmp_path), hub=hub)
        got: list[str] = []
        _collect(late, got, history=True, recovery=True)
        spin_until([late], lambda: len(got) == 4, timeout=20)
        pub.publish(keys.CONTROL, m.Shutdown(reason="tick 4"), cache=10)
        spin_until([late], lambda: len(got) == 5, timeout=20)
        deadline = time.monotonic() + 10
        while len(seen) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
    assert got == [f"tick {i}" for i in range(5)] and late.missed == {}
    assert len(seen) == 5 and late.ledger.received["bytes"] == pub.ledger.sent["bytes"]
    for b in (pub, late):
        b.close()
