"""Plan and campus metadata records: schema round trip, building, inference for old files."""

from __future__ import annotations

import json

import msgpack
import numpy as np
import pytest

from fleet import scenario as scenario_mod
from fleet.view import records as view_meta
from recordings import fleet_meta
from recordings.mcap_io import read_messages
from tests.helpers.view import GOLDEN, robot_configs, with_records


def _load(name):
    sc, _ = scenario_mod.load(str(GOLDEN / f"{name}.toml"))
    return sc


def test_ccl_plan_names_every_robot_and_the_teacher_of_each_stage():
    sc = _load("ccl_small")
    plan = view_meta.build_plan(sc, robot_configs(sc, "r1"))
    assert [(r.id, r.role, r.index) for r in plan.robots] == [
        ("student0", "student", 0), ("teacher1", "teacher", 1), ("teacher2", "teacher", 2),
        ("teacher3", "teacher", 3)]
    assert all(len(r.sessions) == 1 for r in plan.robots)
    assert [(s.stage, s.peer) for s in plan.stages] == [
        (0, ""), (1, "teacher1"), (2, "teacher2"), (3, "teacher3"), (4, "")]
    assert plan.stage_text("student0", 2) == "student0 meets teacher2"


def test_dsi_plan_hands_sessions_out_in_date_order():
    sc = _load("dsi_small")
    plan = view_meta.build_plan(sc, robot_configs(sc, "r1"))
    sessions = [s for s in plan.stages if s.session]
    assert [s.robot for s in sessions] == ["dsi0", "dsi1", "dsi2", "dsi0", "dsi1"]
    assert [s.session for s in sessions] == sorted(s.session for s in sessions)
    assert plan.robot("aggregator").sessions == []
    assert plan.robot("dsi0").sessions == [sessions[0].session, sessions[3].session]


def test_records_round_trip_and_are_plain_json_strings(tmp_path):
    path = with_records("ccl_small", tmp_path / "f.mcap")
    _, meta, complete = read_messages(path)
    assert complete and {"fleet", "plan", "campus", "outcome"} <= set(meta)
    assert all(isinstance(v, str) for rec in meta.values() for v in rec.values())
    campus = json.loads(meta["campus"]["json"])  # readable without this package
    assert campus["partition"] == "grid 10x10" and len(campus["cells"]) == 64
    plan, camp, outcome = fleet_meta.from_records(meta)
    assert plan.mode == "ccl" and not plan.inferred and outcome.status == "ok"
    assert {t.robot for t in camp.tracks} == {"student0", "teacher1", "teacher2", "teacher3"}
    assert fleet_meta.to_records(plan, camp, outcome) == {k: meta[k] for k in
                                                          ("plan", "campus", "outcome")}


def test_a_record_of_another_format_is_refused_clearly():
    plan = fleet_meta.Plan(mode="ccl", robots=[], stages=[])
    recs = fleet_meta.to_records(plan)
    recs["plan"]["format"] = "9"
    with pytest.raises(ValueError, match="format '9'"):
        fleet_meta.from_records(recs)
    recs["plan"] = {"format": "1", "json": '{"mode": 3}'}
    with pytest.raises(ValueError, match="not a valid Plan"):
        fleet_meta.from_records(recs)


def test_trajectories_are_split_at_gaps_and_simplified():
    t = np.r_[np.arange(100.0), 130 + np.arange(50.0)]  # a 30 s gap after frame 99
    x = np.r_[np.arange(100.0), 500 + np.arange(50.0)]
    y = np.zeros(150)
    pieces = view_meta.split_at_gaps(x, y, t)
    assert [len(p) for p in pieces] == [100, 50]
    line = view_meta.simplify(pieces[0])
    assert len(line) == 2 and tuple(line[0]) == (0, 0) and tuple(line[-1]) == (99, 0)
    bend = np.c_[np.r_[np.arange(10.0), np.full(10, 9.0)], np.r_[np.zeros(10), np.arange(10.0)]]
    assert len(view_meta.simplify(bend)) == 3  # the corner stays


def test_campus_tracks_are_the_sessions_cut_at_every_gap():
    from bus_sim.world import World

    sc = _load("ccl_small")
    plan, campus = view_meta.build(sc, robot_configs(sc, "r1"))
    world = World(sc.world, seed=sc.seed)
    for track in campus.tracks:
        s = world.session(track.session)
        dt, step = np.diff(s.t), np.hypot(np.diff(s.x), np.diff(s.y))
        gaps = (dt > view_meta.GAP_FACTOR * np.median(dt)) | (step > view_meta.GAP_JUMP_M)
        assert gaps.sum() > 10  # the sessions have transits: the test is not vacuous
        assert len(track.segments) <= gaps.sum() + 1
        cuts = np.flatnonzero(gaps) + 1
        starts = {(round(float(s.x[i]), 1), round(float(s.y[i]), 1)) for i in np.r_[0, cuts]}
        # every drawn polyline starts where the robot resumed after a gap: none spans one
        assert all(tuple(seg[0]) in starts for seg in track.segments)
        longest = max(float(np.hypot(*np.diff(np.array(seg), axis=0).T).max())
                      for seg in track.segments if len(seg) > 1)
        assert longest < 200  # a straight stretch of road, not a jump across the campus
    n_points = sum(len(seg) for t in campus.tracks for seg in t.segments)
    assert n_points < 4 * 1000  # decimated: small enough for an MCAP metadata record


def test_old_recordings_get_an_inferred_plan():
    msgs, _, _ = read_messages(GOLDEN / "ccl_small.mcap")
    envs = []
    for m in msgs:
        _, kind, _, src, dst, _, stage, _, body = msgpack.unpackb(m.data, strict_map_key=False)
        envs.append((kind, src, dst, stage, body))
    plan = fleet_meta.infer_plan(envs)
    assert plan.inferred and plan.mode == "ccl"
    assert {r.id: r.role for r in plan.robots} == {"student0": "student", "teacher1": "teacher",
                                                   "teacher2": "teacher", "teacher3": "teacher"}
    assert plan.stage_text("student0", 3) == "student0 meets teacher3"


@pytest.mark.parametrize("robot,role", [("j3-teacher1", "teacher"), ("dsi4", "dsi"),
                                        ("supervisor-j0", "supervisor"),
                                        ("aggregator", "aggregator"), ("student0", "student")])
def test_role_from_an_id(robot, role):
    assert fleet_meta.role_of(robot) == role
