"""Bus.ask: a request that does not wait (two robots may ask each other at once), its answer
handled on the asker's thread, retried over a lossy link, recorded for the replay."""

from __future__ import annotations

import time

from bus_sim.bus import AskResult, Bus, BusUnavailable, RemoteError
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.link import LinkSession, Lost
from bus_sim.replay_bus import ReplayBus
from protocol import keys
from protocol import messages as m
from recordings.ledger import Ledger
from recordings.mcap_io import merge, read_messages
from recordings.replay_script import Scripts

RUN = "ask"


def spin(buses: list[Bus], done, timeout: float = 5.0) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, "no answer in time"
        for b in buses:
            b.spin_once(timeout=0.01)


def pair(tmp_path=None):  # noqa: ANN001
    net = InboxNetwork()
    a, b = (InboxBus(RUN, r, Ledger(r, RUN, tmp_path), network=net) for r in ("a", "b"))
    for bus in (a, b):
        bus.serve(keys.CLASSES, lambda env, body, me=bus.robot: m.ClassesReply(
            classes=[ord(me[0]) % 7], num_classes=8), {m.CLASSES_QUERY})
    return a, b


def test_two_robots_ask_each_other_at_once_and_both_get_their_answer(tmp_path):
    a, b = pair(tmp_path)
    got: dict[str, AskResult] = {}
    a.ask("b", keys.CLASSES, m.ClassesQuery(), timeout=5, on_done=lambda r: got.update(a=r))
    b.ask("a", keys.CLASSES, m.ClassesQuery(), timeout=5, on_done=lambda r: got.update(b=r))
    assert a.pending_asks() == b.pending_asks() == 1
    spin([a, b], lambda: len(got) == 2)
    assert got["a"].body == m.ClassesReply(classes=[ord("b") % 7], num_classes=8)
    assert got["b"].body == m.ClassesReply(classes=[ord("a") % 7], num_classes=8)
    assert got["a"].messages == 2 and got["a"].bytes > 0 and got["a"].error is None
    for bus in (a, b):
        sent, recv = bus.ledger.sent, bus.ledger.received
        assert sent["messages"] == recv["messages"] == 2  # its request and its answer
    a.close()
    b.close()


def test_a_lossy_link_retries_and_every_attempt_is_counted():
    a, b = pair()
    link = LinkSession(m.Link(loss=0.5, retries=20, latency_s=0.01), seed=3)
    got: list[AskResult] = []
    a.ask("b", keys.CLASSES, m.ClassesQuery(), timeout=5, link=link, on_done=got.append)
    spin([a, b], lambda: got)
    assert got[0].error is None and link.messages_lost > 0
    lost = a.ledger.lost["messages"] + b.ledger.lost["messages"]
    assert a.ledger.sent["messages"] + b.ledger.sent["messages"] == (
        a.ledger.received["messages"] + b.ledger.received["messages"] + lost)
    # the exchange's count: every request a sent, every answer b sent back (lost or not)
    assert got[0].messages == a.ledger.sent["messages"] + b.ledger.sent["messages"]
    a.close()
    b.close()


def test_every_attempt_lost_ends_at_once_with_lost():
    a, b = pair()
    link = LinkSession(m.Link(loss=0.999, retries=2), seed=1)
    got: list[AskResult] = []
    a.ask("b", keys.CLASSES, m.ClassesQuery(), timeout=5, link=link, on_done=got.append)
    assert len(got) == 1 and isinstance(got[0].error, Lost)  # nothing ever left
    assert a.ledger.sent["messages"] == 3 == a.ledger.lost["messages"]
    a.close()
    b.close()


def test_no_peer_is_unavailable_and_an_error_reply_is_a_remote_error():
    a, b = pair()
    got: list[AskResult] = []
    a.ask("nobody", keys.CLASSES, m.ClassesQuery(), timeout=1, on_done=got.append)
    spin([a], lambda: got)
    assert isinstance(got[0].error, BusUnavailable)
    a.ask("b", keys.CPM, m.ClassesQuery(), timeout=1, on_done=got.append)  # b serves no cpm
    spin([a], lambda: len(got) == 2)
    assert isinstance(got[1].error, BusUnavailable)
    a.ask("b", keys.CLASSES, m.Shutdown(reason=""), timeout=5, on_done=got.append)  # refused kind
    spin([a, b], lambda: len(got) == 3)
    assert isinstance(got[2].error, RemoteError) and got[2].error.code == "unexpected_kind"
    a.close()
    b.close()


def test_a_replay_feeds_the_answer_where_the_robot_handled_it(tmp_path):
    live = tmp_path / "live"
    a, b = pair(live)
    order: list[str] = []
    a.subscribe(keys.REPORT, lambda env, body: order.append(f"pub {body.reason}"),
                {m.SHUTDOWN}, robot="b")
    a.ask("b", keys.CLASSES, m.ClassesQuery(), timeout=5,
          on_done=lambda r: order.append(f"answer {r.body.classes}"))
    b.publish(keys.REPORT, m.Shutdown(reason="first"))
    spin([a, b], lambda: len(order) == 2)
    a.close()
    b.close()
    merge(sorted(live.glob("*.mcap")), tmp_path / "fleet.mcap", {})
    msgs, meta, _ = read_messages(tmp_path / "fleet.mcap")
    again: list[str] = []
    bus = ReplayBus(RUN, "a", Ledger("a", RUN, tmp_path / "replay"),
                    Scripts(msgs, meta).script("a"))
    bus.subscribe(keys.REPORT, lambda env, body: again.append(f"pub {body.reason}"),
                  {m.SHUTDOWN}, robot="b")
    bus.ask("b", keys.CLASSES, m.ClassesQuery(), timeout=5,
            on_done=lambda r: again.append(f"answer {r.body.classes}"))
    assert again == []  # the answer is an input, not a synchronous return
    bus.spin_once()
    bus.spin_once()
    assert again == order
    bus.close()
