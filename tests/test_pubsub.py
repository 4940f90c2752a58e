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
