"""A living fleet of 6 robots in one process (the in-process bus, real PeerRobots on their own
threads, the real world clock): encounters happen exactly when the trajectories put two
robots within range, the ledger equals the merged fleet.mcap (per encounter too), and every
robot replays on its recorded inputs byte for byte."""

from __future__ import annotations

import json
from collections import defaultdict

import pytest

from bus_sim.replay_bus import ReplayBus, ReplayEnded
from fleet.scenario.living import LivingConfig
from protocol.live import CLOCK_ROBOT
from recordings import replay
from recordings.ledger import Ledger
from recordings.mcap_io import iter_fleet, merge, read_messages
from recordings.replay_script import Scripts
from tests.helpers.live import RUN, configs, expected_encounters, run_inprocess

FLEET = LivingConfig(robots=6, duration_s=240, tick_s=5, range_m=50, policy="gossip",
                    strategy="rr", n=2, link={"bandwidth_bps": 64_000, "latency_s": 0.05,
                                              "loss": 0.2, "retries": 3})
KT = ("program.query", "program.pseudo", "cpm.query", "cpm.reply", "error")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    out = tmp_path_factory.mktemp("live") / "robots"
    clock, robots = run_inprocess(FLEET, out)
    mcap = out.parent / "fleet.mcap"
    merge(sorted(out.glob("*.mcap")), mcap, {})
    return clock, robots, out, mcap


def test_encounters_are_exactly_the_trajectories_times_in_range(fleet):
    clock, _, _, _ = fleet
    section = clock.book.section()
    got = {(*e["robots"], e["start_t"], e["end_t"]) for e in section["encounters"]}
    want = expected_encounters(FLEET, configs(FLEET, None))
    assert len(want) >= 10  # the trajectories do bring these robots together
    assert got == want
    for e in section["encounters"]:
        assert e["views_agree"] and sorted(e["seen_by"]) == e["robots"]  # both saw it
        assert e["outcome"] in ("end of simulation", "out of range")
        if e["outcome"] == "end of simulation":
            assert e["end_t"] == FLEET.ticks - 1
    assert len(section["timeline"]) == FLEET.ticks
    assert all(p["robots"] == 6 for p in section["timeline"])


def test_exchanges_are_bounded_by_the_link_and_the_window(fleet):
    clock, _, _, _ = fleet
    ex = clock.book.exchanges
    learned = [e for e in ex if e["outcome"] == "learned"]
    assert learned, "nobody learned anything"
    by_pair = {(*e["robots"], e["start_t"]): e for e in clock.book.encounters()}
    for e in learned:
        enc = next(v for (a, b, s), v in by_pair.items()
                   if {a, b} == {e["student"], e["teacher"]} and v["start_t"] <= e["asked_t"]
                   < max(v["end_t"], v["start_t"] + 1))
        assert e["arrived_s"] < enc["end_s"] or enc["outcome"] == "end of simulation"
        assert e["arrived_s"] >= e["asked_s"]  # latency + bytes / bandwidth, retries
    # 20 % loss: some attempts were lost and retried (more messages than 2 per exchange)
    assert any(e["messages"] > 2 for e in ex)


def test_the_ledger_equals_fleet_mcap(fleet):
    clock, robots, out, mcap = fleet
    ledgers = [json.loads(p.read_text()) for p in sorted(out.glob("*.ledger.json"))]
    assert len(ledgers) == 7  # six robots and the clock
    msgs = list(iter_fleet(mcap))
    assert sum(d["sent"]["messages"] for d in ledgers) == len(msgs)
    assert sum(d["sent"]["bytes"] for d in ledgers) == sum(len(m.data) for m in msgs)
    lost = sum(d["lost"]["bytes"] for d in ledgers)
    assert lost > 0
    # per encounter: its bytes are the knowledge-transfer messages between the two robots
    # sent in its ticks, as fleet.mcap holds them
    kt: dict[tuple[str, str, int], int] = defaultdict(int)
    for m in msgs:
        e = replay._plain(m)
        if e[1] in KT:
            a, b = sorted((e[3], e[4]))
            kt[(a, b, e[6])] += len(m.data)
    section = clock.book.section()
    total = 0
    for enc in section["encounters"]:
        a, b = enc["robots"]
        in_mcap = sum(v for (x, y, t), v in kt.items()
                      if (x, y) == (a, b) and enc["start_t"] <= t < max(enc["end_t"],
                                                                        enc["start_t"] + 1))
        assert enc["bytes"] == in_mcap, enc
        total += in_mcap
    assert total == sum(kt.values()) == section["timeline"][-1]["kt_bytes"]


def test_every_robot_replays_identically_on_its_recorded_inputs(fleet, tmp_path):
    _, robots, _, mcap = fleet
    msgs, meta, _ = read_messages(mcap)
    scripts = Scripts(msgs, meta)
    from agents.peer import PeerRobot

    for robot in robots:
        rid = robot.cfg.robot
        bus = ReplayBus(RUN, rid, Ledger(rid, RUN, tmp_path), scripts.script(rid))
        try:
            PeerRobot(robot.cfg, bus).run()  # its last recorded input is the shutdown
        except ReplayEnded:
            pytest.fail(f"{rid} did not reach its recorded shutdown")
        finally:
            bus.close()
    fresh = [m for p in sorted(tmp_path.glob("*.mcap")) for m in read_messages(p)[0]]
    recorded = [m for m in msgs if replay.envelope_src(m) != CLOCK_ROBOT]
    verdict = replay.compare(recorded, fresh, exact=True)
    assert verdict.verdict == replay.IDENTICAL, verdict.summary()
