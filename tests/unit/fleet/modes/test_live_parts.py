"""Living-fleet parts on their own: motion in virtual time, radio windows, the encounter
policies, the scenario's [living] table, and the encounter split at the wire."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.config import LearningConfig
from agents.learning.ccl.encounter import EncounterSpec, LocalTeacher, meet
from agents.learning.ccl.wire import WireEncoding
from agents.learning.mlp import state_digest
from agents.peer_exchange import (
    answer_program,
    finish_exchange,
    own_student,
    plan_exchange,
    teacher_view,
)
from agents.peer_policy import Candidate, choose
from bus_sim.motion import Pose, Track, offset_s, predicted_window
from bus_sim.world import World
from fleet import scenario
from fleet.modes.living.plan import planned_peers
from protocol.messages import ClassesReply


def test_a_track_is_the_last_frame_at_or_before_its_time_and_loops():
    t = np.array([100.0, 101.0, 102.0, 110.0])  # a gap between frames 2 and 3
    tr = Track(t, np.array([0.0, 1.0, 2.0, 50.0]), np.zeros(4), np.zeros(4), offset_s=0.5)
    assert tr.duration == 11.0
    assert tr.pose(0.0).x == 0.0 and tr.pose(0.6).x == 1.0  # 0.5 + 0.6 = 1.1 -> frame 1
    assert tr.pose(0.0).vx == 1.0
    assert tr.pose(2.0).x == 2.0 and tr.pose(2.0).vx == 0.0  # no velocity across the gap
    assert tr.pose(11.0).x == tr.pose(0.0).x  # one duration later: the same frame
    assert offset_s(3000.0, 1, 3) == 1000.0
    with pytest.raises(ValueError):
        offset_s(3000.0, 3, 3)


def test_predicted_window_solves_the_range_circle():
    a = Pose(0.0, 0.0, 0.0, 0.0, 0.0)
    b = Pose(0.0, 0.0, 0.0, 2.0, 0.0)  # moving away north at 2 m/s
    assert predicted_window(a, b, 50.0, 1000.0) == pytest.approx(25.0)
    assert predicted_window(a, Pose(30.0, 40.0, 0, 0, 0), 50.0, 99.0) == 99.0  # at rest
    assert predicted_window(a, Pose(60.0, 0.0, 0, 0, 0), 50.0, 99.0) == 0.0  # out of range
    c = Pose(-40.0, 0.0, 0.0, 1.0, 0.0)  # crossing: in range until x = +50
    assert predicted_window(a, c, 50.0, 1000.0) == pytest.approx(90.0)


def test_policies():
    cands = [Candidate("r2", 30.0, frozenset({1, 2, 3})), Candidate("r1", 40.0, frozenset({9})),
             Candidate("r3", 10.0, frozenset({1}))]
    known = frozenset({1, 2})
    assert choose("gossip", "r0", "r0", known, cands) == "r3"  # nearest first
    assert choose("traveller", "r0", "r0", known, cands) == "r3"
    assert choose("traveller", "r5", "r0", known, cands) is None  # only the traveller asks
    # novelty: r1 brings 1 new class of 1 (ratio 1.0), r2 1 of 3; r3 nothing new
    assert choose("novelty", "r0", "r0", known, cands) == "r1"
    assert choose("novelty", "r0", "r0", frozenset({1, 2, 3, 9}), cands) is None
    assert choose("gossip", "r0", "r0", known, []) is None


def test_fleet_table_is_validated_with_the_key_named(tmp_path):
    base = 'name = "f"\nmode = "living"\n[living]\nrobots = 4\n'
    sc = scenario.parse(base + 'events = [{kind = "kill", robot = "r03", at_s = 10}]\n')
    assert sc.living.ticks == int(1800 // 5) + 1
    for bad, where in (("robots = 4\nrobots = 5\n", "TOML"), ('policy = "chaos"\n', "policy"),
                       ('events = [{kind = "kill", robot = "r09", at_s = 1}]\n',
                        "events: robot 'r09'"),
                       ('events = [{kind = "kill", robot = "r01", at_s = 1, by = "outside"}]\n',
                        "by = .outside. is for joins"),
                       ("range_m = -1\n", "range_m"), ("colour = 1\n", "colour")):
        with pytest.raises(scenario.ScenarioError, match=where):
            scenario.parse(base.replace("robots = 4\n", "") + bad if "robots" in bad
                           else base + bad)


def test_robots_that_join_later_are_planned_and_members_of_the_run(tmp_path):
    """`fleet robot --id r03` finds a joiner in the plan; every robot counts it a member (its
    requests are in the run's books), and the clock too."""
    from fleet.modes.select import planned_configs

    text = ('name = "f"\nmode = "living"\n[living]\nrobots = 4\nevents = [{kind = "join", '
            'robot = "r03", at_s = 10, by = "outside"}]\n')
    cfgs = planned_configs(scenario.parse(text), "run-1", tmp_path)
    assert [c.robot for c in cfgs] == ["r00", "r01", "r02", "r03"]
    assert all(c.members == ["clock", "r00", "r01", "r02", "r03"] for c in cfgs)


def test_sessions_and_offsets_of_a_large_fleet():
    dates = World(seed=0).training_dates
    peers = planned_peers(scenario.parse('name = "f"\nmode = "living"\n[living]\nrobots = 64\n'
                                         ).living, dates)
    assert [p.robot for p in peers[:3]] == ["r00", "r01", "r02"]
    assert peers[25].session == peers[0].session == dates[0]
    assert (peers[0].replica, peers[25].replica, peers[50].replica) == (0, 1, 2)
    assert peers[0].replicas == 3 and peers[24].replicas == 2  # 64 = 2 * 25 + 14


def test_the_two_pass_exchange_is_the_one_encounter():
    """plan (request captured, nothing trained), the teacher's answer, finish == meet()."""
    w = World(seed=0)
    cfg = LearningConfig(hidden=32).experiment_config()
    a = own_student(*w.features(w.training_dates[0]), w.num_classes, seed=0, index=0, cfg=cfg,
                    strategy="boundary")
    b = own_student(*w.features(w.training_dates[1]), w.num_classes, seed=0, index=1, cfg=cfg,
                    strategy="boundary")
    spec = EncounterSpec("boundary", 3, WireEncoding(), seed=0, scenario=0, stage=1)
    classes = ClassesReply(classes=b.known.tolist(), num_classes=w.num_classes)
    sent = plan_exchange(a, classes, spec, cfg,
                         fit=lambda n, p, k: (2, "topk"))  # a budget fit: N 2, top-k
    assert sent.fitted == (2, "topk") and sent.body.p_enc == "topk" and sent.body.request.n == 2
    split = finish_exchange(a, classes, sent, answer_program(b, sent.body), spec, cfg)
    whole = meet(a, LocalTeacher(teacher_view(b)), spec, cfg, fit=lambda n, p, k: (2, "topk"))
    assert state_digest(split.student.model) == state_digest(whole.student.model)
    assert (split.pseudo_samples, split.payload_bytes) == (whole.pseudo_samples,
                                                           whole.payload_bytes)
    assert math.isfinite(split.payload_bytes) and split.pseudo_samples == 2 * len(b.known)
