"""Poses on spatial keys against all-to-all discovery, on one scenario and seed (in-process,
real PeerRobots and the real clock): the same encounters, exchanges and learning, byte for
byte the same bytes sent, with fewer pose messages handled; each robot waited only for the
robots the clock's tick lists in a cell its radio reaches, and followed one family of key
expressions (`.../pose/<cell>/*`, none intersecting another)."""

from __future__ import annotations

import random
import statistics
from collections import Counter
from types import SimpleNamespace

import pytest

from agents.peer import PeerRobot
from fleet.modes.living import discovery
from fleet.scenario.living import LivingConfig
from tests.helpers.live import configs, expected_encounters, run_inprocess

# Two in-process fleets in one fixture: minutes on a loaded 2-core machine.
pytestmark = pytest.mark.timeout(900)

BASE = {"robots": 6, "duration_s": 100, "tick_s": 5, "range_m": 50, "policy": "gossip",
        "strategy": "rr", "n": 2, "link": {"bandwidth_bps": 64_000, "latency_s": 0.05,
                                            "loss": 0.2, "retries": 3}}


@pytest.fixture(scope="module")
def both():
    out = {}
    for mode in ("spatial", "all"):
        f = LivingConfig(**BASE, discovery=mode)
        clock, robots = run_inprocess(f, None)
        out[mode] = (f, clock.book.section(), [r.discovery_record() for r in robots])
        out[mode + " following"] = [set(r.following) if r.spatial else set() for r in robots]
    return out


def _without_mid_run_sent_bytes(section: dict) -> dict:
    # sent_bytes is a mid-run snapshot (answers sent before or after a status: timing);
    # its final value is compared.
    tl = section["timeline"]
    return {**section, "timeline": [{k: v for k, v in p.items() if k != "sent_bytes"}
                                    for p in tl], "sent_final": tl[-1]["sent_bytes"]}


def test_encounters_exchanges_and_learning_are_identical(both):
    f, spatial, _ = both["spatial"]
    _, everyone, _ = both["all"]
    assert spatial["counts"]["encounters"] >= 5 and spatial["counts"]["exchanges"] >= 5
    assert _without_mid_run_sent_bytes(spatial) == _without_mid_run_sent_bytes(everyone)
    got = {(*e["robots"], e["start_t"], e["end_t"]) for e in spatial["encounters"]}
    assert got == expected_encounters(f, configs(f, None))


def test_spatial_keys_handle_fewer_poses_and_wait_only_for_the_neighbourhood(both):
    f, _, recs = both["spatial"]
    _, _, all_recs = both["all"]
    for r in all_recs:  # all-to-all: every other robot's pose, every tick
        assert r["poses"] == [[5, f.ticks]] and r["neighbours"] == [5 * f.ticks, f.ticks]
    for r, a in zip(recs, all_recs, strict=True):
        assert r["refused"] == r["stale"] == r["missed"] == 0
        # the first tick: everyone is new, everyone is heard; none more than everyone
        assert max(n for n, _ in r["poses"]) == 5 and sum(k for _, k in r["poses"]) == f.ticks
        assert r["neighbours"][1] == f.ticks and r["neighbours"][0] <= 5 * f.ticks
        assert sum(n * k for n, k in r["poses"]) < sum(n * k for n, k in a["poses"])
    s = discovery.summarize([discovery.Record(**{**r, "wall_s": discovery.WallSplit(
        **r["wall_s"])}) for r in recs])
    a = discovery.summarize([discovery.Record(**{**r, "wall_s": discovery.WallSplit(
        **r["wall_s"])}) for r in all_recs])
    assert s["poses_total"] < a["poses_total"] == 6 * 5 * f.ticks
    assert s["neighbourhood_mean"] < a["neighbourhood_mean"] == 5
    assert s["mode"] == ["spatial"] and set(s["wall_per_virtual_hour_s"]) == {
        "learning", "waiting", "bus"}
    # one family: `fleet/<run>/*/pose/<cell or new>/*`, never `.../pose/*/<cell>`
    for following in both["spatial following"]:
        assert following and all(p.split("/")[-1] == "*" and p.split("/")[-2] != "*"
                                 for p in following), following
    assert both["all following"] == [set()] * 6


def test_a_robot_keeps_its_pose_counts_bounded_and_the_summary_is_the_per_tick_one():
    """The per-tick counts fold into a histogram as ticks close: a long run keeps a few
    entries, and the fleet's median, mean, max and total are those of the per-tick lists."""
    rng = random.Random(3)
    per_robot = []
    records = []
    for first in (0, 7):
        robot = PeerRobot.__new__(PeerRobot)
        robot.pose_counts, robot._fold_next, robot.stale_poses, robot.missed = {}, 0, 0, 0
        robot.pose_hist = Counter()
        robot.first_t = -1
        counts = {}
        for t in range(max(0, first - 3), 400):  # ticks before its first are not its own
            for _ in range(rng.randrange(0, 9)):
                robot._count_pose(t)
                counts[t] = counts.get(t, 0) + 1
            if t >= first:
                robot.first_t = first
                robot._fold(t + 1)
            assert len(robot.pose_counts) <= 4
        robot.t = 399
        robot.near_sum, robot.near_ticks = 3 * 400, 400
        robot.refused_poses = robot.learning_s = 0
        robot.p = SimpleNamespace(discovery="spatial", tick_s=5.0)
        robot.bus = SimpleNamespace(work={"query_s": 0.0, "idle_s": 0.0, "sample_s": 0.0,
                                          "reply_s": 0.0})
        rec = robot.discovery_record()
        per_robot += [counts.get(t, 0) for t in range(first, 400)]
        records.append(discovery.Record(**{**rec, "wall_s": discovery.WallSplit(
            **rec["wall_s"])}))
    s = discovery.summarize(records)
    assert s["poses_per_robot_tick"] == {"median": statistics.median(per_robot),
                                         "mean": round(statistics.fmean(per_robot), 2),
                                         "max": max(per_robot)}
    assert s["poses_total"] == sum(per_robot) and s["neighbourhood_mean"] == 3
    for values in ([1, 2], [2, 2, 5], [0, 4, 4, 9], [7]):
        assert discovery._median(Counter(values)) == \
            statistics.median(values)


def test_a_pose_whose_key_is_not_where_it_is_is_refused_and_changes_nothing(tmp_path):
    from agents.peer import PeerRobot
    from bus_sim.inbox_bus import InboxBus, InboxNetwork
    from protocol import cells, keys
    from protocol import live as lv
    from recordings.ledger import Ledger
    from tests.helpers.live import RUN

    f = LivingConfig(**BASE)
    cfg = configs(f, None)[0]
    net = InboxNetwork()
    robot = PeerRobot(cfg, InboxBus(RUN, cfg.robot, Ledger(cfg.robot, RUN, None), network=net))
    other = InboxBus(RUN, "r01", Ledger("r01", RUN, None), network=net)
    robot.setup()
    robot.register()
    side = f.range_m / f.cells_per_range
    body = lv.PoseReport(t=0, x=10.0, y=20.0, heading=0.0, vx=0.0, vy=0.0, classes=[0],
                         num_classes=robot.C, hops=[0])
    here = cells.chunk(cells.cell_of(10.0, 20.0, side))
    elsewhere = cells.chunk(cells.cell_of(500.0, 20.0, side))
    other.publish(keys.POSE, body, key=keys.pose_key(RUN, "r01", elsewhere, here))
    while robot.bus.spin_once(timeout=0.1):
        pass
    assert robot.refused_poses == 1 and robot.poses == {}
    other.publish(keys.POSE, body, key=keys.pose_key(RUN, "r01", here, elsewhere))
    while robot.bus.spin_once(timeout=0.1):
        pass
    assert robot.refused_poses == 1 and robot.poses[0]["r01"] == body
    for b in (robot.bus, other):
        b.close()


def test_a_robot_waits_for_whom_the_tick_lists_near_and_publishes_where_it_lists_it():
    """Whom to wait for comes with the clock's tick (each robot's cell, from its status of
    the last tick): those in a cell the robot's radio reaches and those listed `new`; its own
    pose goes on the key of the cell the tick lists for it (`new` if none), its status says
    its cell at the next tick, and it follows the cells it reaches then."""
    from agents.peer import PeerRobot
    from bus_sim.inbox_bus import InboxBus, InboxNetwork
    from protocol import cells, keys
    from protocol import live as lv
    from recordings.ledger import Ledger
    from tests.helpers.live import RUN

    f = LivingConfig(**BASE)
    cfg = configs(f, None)[0]
    net = InboxNetwork()
    robot = PeerRobot(cfg, InboxBus(RUN, cfg.robot, Ledger(cfg.robot, RUN, None), network=net))
    spy = InboxBus(RUN, "r09", Ledger("r09", RUN, None), network=net)
    keys_seen: list[str] = []
    spy.follow(keys.POSE, lambda env, body, key: keys_seen.append(key), {lv.POSE},
               [keys.pose_pattern(RUN)])
    statuses: list[lv.StatusReport] = []
    spy.subscribe(keys.REPORT, lambda env, body: statuses.append(body), {lv.STATUS})
    robot.setup()
    robot.register()
    roster = ["r00", "r01", "r02", "r03"]

    def spin() -> None:
        for b in (robot.bus, spy, robot.bus):
            while b.spin_once(timeout=0.1):
                pass

    robot.on_tick(None, lv.Tick(t=0, t_s=0.0, roster=roster, cells=["new"] * 4, last=False))
    spin()
    assert robot.expect == {"r01", "r02", "r03"}  # its first tick: everyone
    assert keys_seen[-1].split("/")[4] == cells.NEW
    side = f.range_m / f.cells_per_range
    t_s = f.tick_s
    mine = robot._cell(t_s)
    near = sorted(robot._reach(t_s) - {mine})[0]
    far = (mine[0] + 10 * f.cells_per_range, mine[1])
    assert far not in robot._reach(t_s) and side > 0
    robot.met_t = 0  # (its poses of tick 0 are not needed here: as if met)
    robot._moved()
    assert robot.coming == {keys.pose_pattern(RUN, now=cells.NEW)} | {
        keys.pose_pattern(RUN, now=cells.chunk(c)) for c in robot._reach(t_s)}
    robot.on_tick(None, lv.Tick(t=1, t_s=t_s, roster=roster, cells=[
        cells.chunk(mine), cells.chunk(near), cells.chunk(far), "new"], last=False))
    spin()
    assert robot.expect == {"r01", "r03"}  # r02 is listed out of reach
    assert robot.following == robot.coming
    assert keys_seen[-1].split("/")[4] == cells.chunk(mine)
    me = robot.poses[1][robot.me]
    away = lv.PoseReport(t=1, x=me.x + 5 * f.range_m, y=me.y, heading=0.0, vx=0.0, vy=0.0,
                         classes=[0], num_classes=robot.C, hops=[0])
    robot.on_pose(SimpleNamespace(src="r01"), away)
    assert robot.met_t == 0 and not statuses  # r03 still to come
    robot.on_pose(SimpleNamespace(src="r03"), away)
    spin()
    assert robot.met_t == 1 and [s.t for s in statuses] == [1]
    assert statuses[0].next_cell == cells.chunk(robot._cell(2 * t_s))
    with pytest.raises(RuntimeError, match="as said last tick"):  # listed elsewhere
        robot.on_tick(None, lv.Tick(t=2, t_s=2 * t_s, roster=roster, cells=[
            cells.chunk(far), "new", "new", "new"], last=False))
    for b in (robot.bus, spy):
        b.close()


def test_an_encounter_whose_peer_the_tick_drops_ends_at_that_tick_before_its_token_goes():
    """The clock dropped the peer from this tick's roster (it left, or its host was cut off)
    while its token is still up here: the encounter ends `peer left` at this tick, the one
    the peer's side says too (docs/fleet.md, "Across hosts"), not when the token goes."""
    from agents.peer import PeerRobot, _Open
    from bus_sim.inbox_bus import InboxBus, InboxNetwork
    from protocol import live as lv
    from recordings.ledger import Ledger
    from tests.helpers.live import RUN

    f = LivingConfig(**BASE)
    cfg = configs(f, None)[0]
    net = InboxNetwork()
    robot = PeerRobot(cfg, InboxBus(RUN, cfg.robot, Ledger(cfg.robot, RUN, None), network=net))
    robot.setup()
    robot.register()
    robot.on_tick(None, lv.Tick(t=0, t_s=0.0, roster=["r00", "r01", "r02"],
                                cells=["new"] * 3, last=False))
    robot.open["r01"] = _Open(0, 0.0)
    robot.open["r02"] = _Open(0, 0.0)
    robot.met_t = robot.status_t = 0  # as if tick 0 was met and reported
    robot.on_tick(None, lv.Tick(t=1, t_s=f.tick_s, roster=["r00", "r02"],
                                cells=["new", "new"], last=False))
    assert set(robot.open) == {"r02"}
    assert [(e.peer, e.start_t, e.end_t, e.end_s, e.outcome) for e in robot.ended_enc] == [
        ("r01", 0, 1, f.tick_s, "peer left")]
    robot.bus.close()
