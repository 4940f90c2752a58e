"""A followed subscription (Bus.follow, the living fleet's poses on spatial keys): a publication
matching several of its key expressions is handled once, with its key; moving it stops what
it left and starts what it took, over the in-process network and a real Zenoh hub; a robot
can publish only on its own keys."""

from __future__ import annotations

import time

import pytest

from bus_sim.bus import Bus
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.zenoh_bus import ZenohBus
from protocol import keys
from protocol import live as lv
from recordings.ledger import Ledger

RUN = "fo"


def pose(t: int, x: float = 0.0) -> lv.PoseReport:
    return lv.PoseReport(t=t, x=x, y=0.0, heading=0.0, vx=0.0, vy=0.0, classes=[0],
                         num_classes=4, hops=[0])


def spin(buses: list[Bus], seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for b in buses:
            b.spin_once(timeout=0.01)


def follow_and_move(make, wait: float) -> None:  # noqa: ANN001
    pub, sub = make("r1"), make("r2")
    got: list[tuple[int, str]] = []
    handler = lambda env, body, key: got.append((body.t, key))  # noqa: E731
    both = [keys.pose_pattern(RUN, now="0_0"), keys.pose_pattern(RUN, nxt="1_0")]
    sub.follow(keys.POSE, handler, {lv.POSE}, both)
    time.sleep(wait)  # subscriptions propagate (Zenoh)
    k = keys.pose_key(RUN, "r1", "0_0", "1_0")  # matches both patterns
    pub.publish(keys.POSE, pose(0), key=k)
    pub.publish(keys.POSE, pose(1), key=keys.pose_key(RUN, "r1", "5_5", "5_5"))  # neither
    spin([pub, sub], wait + 0.2)
    assert got == [(0, k)]  # once, with its key
    assert sub.ledger.summary()["received"]["messages"] == 1
    # moved: the next cell only (the "now" pattern goes)
    sub.follow(keys.POSE, handler, {lv.POSE}, [keys.pose_pattern(RUN, nxt="1_0")])
    time.sleep(wait)
    pub.publish(keys.POSE, pose(2), key=keys.pose_key(RUN, "r1", "0_0", "0_0"))  # left
    k3 = keys.pose_key(RUN, "r1", "0_0", "1_0")
    pub.publish(keys.POSE, pose(3), key=k3)
    spin([pub, sub], wait + 0.2)
    assert got == [(0, k), (3, k3)]
    with pytest.raises(ValueError, match="not a key of r1"):  # only its own keys
        pub.publish(keys.POSE, pose(4), key=keys.pose_key(RUN, "r2", "0_0", "1_0"))
    with pytest.raises(ValueError, match="no key expression"):
        sub.follow(keys.POSE, handler, {lv.POSE}, ["fleet/other/*/pose/*/*"])
    for b in (pub, sub):
        b.close()


def test_in_process(tmp_path):
    net = InboxNetwork()
    follow_and_move(lambda r: InboxBus(RUN, r, Ledger(r, RUN, tmp_path), network=net), 0.0)


def test_zenoh_hub(hub, tmp_path):
    follow_and_move(lambda r: ZenohBus(RUN, r, Ledger(r, RUN, tmp_path), hub=hub), 0.3)


def test_a_pose_key_names_its_robot_and_two_cells():
    k = keys.pose_key(RUN, "r1", "new", "-3_12")
    assert k == "fleet/fo/r1/pose/new/-3_12"
    assert keys.parse(k) == (RUN, "r1", keys.POSE)
    for bad in ("fleet/fo/r1/pose/x_1/0_0", "fleet/fo/r1/pose/0_0/new",
                "fleet/fo/r1/pose/0_0/*", "fleet/fo/r1/report/0_0/0_0"):
        with pytest.raises(ValueError):
            keys.parse(bad)
    with pytest.raises(ValueError):
        keys.pose_key(RUN, "r1", "0_0", "new")  # the next cell is a cell
    with pytest.raises(ValueError):
        keys.pose_pattern(RUN, now="0/0")
