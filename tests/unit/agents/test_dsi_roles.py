"""DSI fleet roles in-process: session data, wire bodies, the aggregator robot's handler,
durable state, size planning, and the star data path with teacher labels vs the pooled W."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from msgspec.structs import replace

from agents.aggregator import AggregatorRobot, read_state, state_path
from agents.config import RobotConfig
from agents.dsi_config import DsiConfig
from agents.dsi_node import observe
from agents.learning.analytic import Aggregator, DsiNode, Statistics
from agents.learning.analytic.experiment import world_tasks
from agents.learning.analytic.fleet_data import (
    RidgeTeacher,
    centralised,
    min_class_count,
    rel_diff,
    session_data,
)
from bus_sim.world import World, WorldConfig
from fleet import scenario as scenario_mod
from fleet.modes.dsi.plan import size_check
from protocol import dsi
from protocol import stats as wire
from protocol.envelope import Envelope, ProtocolError, decode, encode
from tests.helpers.paths import ROOT

SCENARIOS = ROOT / "scenarios"
WORLD = WorldConfig(descriptor_dim=16)
RUN = "unit-run"


@pytest.fixture(scope="module")
def world():
    return World(WORLD, seed=0)


def _scenario(**dsi_kw) -> scenario_mod.Scenario:
    return scenario_mod.Scenario(name="unit", mode="dsi", dsi=DsiConfig(**dsi_kw), world=WORLD)


def test_session_data_is_the_experiment_engines_cut(world):
    cfg = DsiConfig(nodes=1, sessions=2, pattern=2, train_per_session=40, test_per_session=15)
    tasks, classes = world_tasks(world, "netvlad", patterns=(2,), sessions=2,
                                 train_per_session=40, test_per_session=15, seed=3)
    for i, task in enumerate(tasks):
        d = session_data(world, i, world.training_dates[i], cfg, seed=3)
        assert np.array_equal(d.X_train, task.X_train) and np.array_equal(d.X_test, task.X_test)
        assert np.array_equal(d.y_train, task.y_train[:, 0])
        assert np.array_equal(d.y_test, task.y_test[:, 0])
    assert classes == (world.s2_num_classes(2),)


def _stats(n: int, seed: int, dim: int = 16, classes: int = 23) -> Statistics:
    rng = np.random.default_rng(seed)
    s = Statistics(dim, classes)
    s.update(rng.standard_normal((n, dim)).astype(np.float32), rng.integers(0, classes, n))
    return s


@pytest.mark.parametrize("n", [3, 200])  # raw (few samples) and dense
def test_stats_bodies_round_trip_through_the_envelope(n):
    s = _stats(n, 1)
    body = s.to_message(seq=7)
    assert dsi.encoding(body) == ("raw" if n == 3 else "dense")
    payload = encode(body, run=RUN, src="dsi0", dst="aggregator", seq=0, stage=1, t=0)
    _, back = decode(payload, run=RUN)
    assert back == body and back.seq == 7
    t = Statistics.from_message(back)
    assert t.count == n and np.array_equal(t.R, s.R) and np.array_equal(t.Q, s.Q)
    assert len(payload) - wire.payload_nbytes(s.to_message()) < 300  # framing is small


def _robot(tmp_path, world_cfg=WORLD) -> AggregatorRobot:
    cfg = RobotConfig(run=RUN, robot="aggregator", role="aggregator", index=0,
                      hub="tcp/127.0.0.1:1", out_dir=str(tmp_path), seed=0, session="",
                      world=world_cfg.model_dump(mode="json"),
                      params={"dsi": DsiConfig().model_dump(mode="json"),
                              "peers": ["dsi0", "dsi1", "dsi2"]})
    r = AggregatorRobot(cfg, bus=None)  # handlers are called directly: no bus needed
    r.setup()
    return r


def _env(src: str, kind: str) -> Envelope:
    return Envelope(1, kind, RUN, src, "aggregator", 0, 1, 0, None)  # type: ignore[arg-type]


def _send(robot: AggregatorRobot, src: str, body: dsi.StatsBody):
    return robot.stats(_env(src, dsi.STATS_DENSE), body)


def _snapshot(robot: AggregatorRobot):
    return robot.agg.count, robot.agg.total.R, len(robot.seen), robot.path.read_bytes()


def test_aggregator_dedups_refuses_and_persists_before_ack(tmp_path):
    robot = _robot(tmp_path)
    a, b = _stats(5, 1), _stats(300, 2)
    ack = _send(robot, "dsi0", a.to_message())
    assert ack.accepted and ack.count == 5 and ack.messages == 1
    assert read_state(robot.path).seen[0][:2] == ("dsi0", 0)  # on disk before the ack
    ack = _send(robot, "dsi1", b.to_message())
    assert ack.accepted and ack.count == 305
    before = _snapshot(robot)
    dup = _send(robot, "dsi1", b.to_message())  # duplicate: no change
    assert not dup.accepted and dup.count == 305
    with pytest.raises(ProtocolError) as e:  # same (robot, seq), other content
        _send(robot, "dsi1", a.to_message())
    assert e.value.code == "rejected"
    with pytest.raises(ProtocolError) as e:  # a robot that is no node of this run
        _send(robot, "dsi9", _stats(7, 3).to_message())
    assert e.value.code == "rejected" and "not a DSI node" in e.value.detail
    after = _snapshot(robot)  # refused before any state changed
    assert after[0] == before[0] and np.array_equal(after[1], before[1]) and after[2:] == before[2:]
    good = b.to_message()
    tri = np.frombuffer(good.R, "<f8").copy()
    bad_bodies = {
        "non_finite": replace(good, R=np.where(np.arange(tri.size) == 3, np.nan, tri).tobytes()),
        "shape": replace(good, R=good.R[:-8]),
        "count": replace(good, count=0),
        "not_psd": replace(good, R=(-tri).tobytes()),
    }
    full = b.R
    full[0, 1] += 1.0  # an asymmetric R can only travel as a full D x D matrix
    bad_bodies["asymmetric"] = replace(good, R=np.ascontiguousarray(full, "<f8").tobytes())
    for code, msg in bad_bodies.items():
        with pytest.raises(ProtocolError) as e:
            _send(robot, "dsi2", msg)
        assert e.value.code == "invalid_body"
        want = "shape" if code == "asymmetric" else code  # a full R has the wrong length
        assert f"[{want}]" in e.value.detail
        after = _snapshot(robot)
        assert after[0] == before[0] and np.array_equal(after[1], before[1])
        assert after[2:] == before[2:]
    wrong_dim = _stats(300, 3, dim=8)
    with pytest.raises(ProtocolError) as e:
        _send(robot, "dsi2", wrong_dim.to_message())
    assert e.value.code == "invalid_body" and "[shape]" in e.value.detail
    W = np.frombuffer(robot.model(_env("x", dsi.MODEL_QUERY), dsi.ModelQuery()).W, "<f8")
    assert rel_diff(W.reshape(16, -1), (a + b).solve(1.0)) < 1e-12
    # A restarted aggregator reloads its durable total and still knows every (robot, seq).
    again = _robot(tmp_path)
    assert again.agg.count == 305 and set(again.seen) == {("dsi0", 0), ("dsi1", 0)}
    assert not _send(again, "dsi0", a.to_message()).accepted
    W2 = np.frombuffer(again.model(_env("x", dsi.MODEL_QUERY), dsi.ModelQuery()).W, "<f8")
    assert rel_diff(W2, W) < 1e-12
    assert state_path(tmp_path, "aggregator") == robot.path


def test_star_data_path_with_teacher_labels_equals_the_pooled_solution(world):
    sc = _scenario(nodes=2, sessions=4, labels="teacher", tau=2.5, train_per_session=30,
                   test_per_session=10, teacher_session=5)
    d = sc.dsi
    C = world.s2_num_classes(d.pattern)
    teacher = RidgeTeacher(world, d, sc.seed)
    nodes = [DsiNode(f"dsi{k}", 16, C, tau=d.tau, min_class_count=min_class_count(d))
             for k in range(d.nodes)]
    agg = Aggregator(16, C)
    admitted = 0
    for i, k in d.assignment().items():
        data = session_data(world, i, world.training_dates[i], d, sc.seed)
        admitted += observe(nodes[k], data, teacher)
        body = nodes[k].flush()
        if body is not None:  # through the envelope and back
            _, back = decode(encode(body, run=RUN, src=nodes[k].robot, dst="aggregator",
                                    seq=0, stage=1, t=0), run=RUN)
            assert agg.add(nodes[k].robot, back.seq, back)
    assert 0 < admitted < 4 * 30  # the entropy filter admitted some, not all
    pooled, tests = centralised(World(sc.world, seed=sc.seed), sc.dsi, sc.seed, list(range(4)))
    held = sum(n.withheld for n in nodes)  # classes still below min_class_count
    assert pooled.count == agg.count == admitted - held and held > 0
    assert rel_diff(agg.solve(d.lam), pooled.solve(d.lam)) < 1e-12
    assert len(tests) == 4


def test_statistics_of_any_size_are_planned_in_chunks():
    paper, _ = scenario_mod.load(SCENARIOS / "paper_dsi.toml")
    assert not paper.dsi.allow_raw  # the paper's privacy promise: dense sums only
    p2p = paper.model_copy(
        update={"dsi": paper.dsi.model_copy(update={"topology": "p2p", "nodes": 3})})
    assert size_check(paper) == [] and size_check(p2p) == []  # 68 MB travel as 65 chunks
    from protocol.chunks import max_chunks

    assert max_chunks(4096, 23) == 65 and max_chunks(256, 23) == 1
    quick, _ = scenario_mod.load(SCENARIOS / "dsi_quick.toml")
    assert size_check(quick) == []


@pytest.mark.parametrize("text, what", [
    ("[dsi]\nnodes = 4\nsessions = 3\n", "must not exceed sessions"),
    ("[dsi]\ntau = 1.0\n", "labels = 'teacher'"),
    ("[dsi]\ntopology = \"ring\"\n", "dsi.topology"),
    ("[dsi]\nlambda = 1.0\n", "unknown key"),
])
def test_bad_dsi_table_is_named(text, what):
    with pytest.raises(scenario_mod.ScenarioError) as e:
        scenario_mod.parse('name = "x"\nmode = "dsi"\n' + text)
    assert what in str(e.value)


def test_fuzzed_aggregator_answers_typed_errors_and_changes_nothing_when_refusing(tmp_path):
    """Mutated statistics through the real Bus dispatch (agents/fuzzing.py's InboxBus)."""
    import hashlib
    import random
    import time

    import msgpack

    from agents.fuzzing import InboxBus, _mutate_tree
    from protocol import keys
    from protocol.messages import ERROR_CODES
    from recordings.ledger import Ledger

    robot = _robot(tmp_path)
    bus = InboxBus(RUN, "aggregator", Ledger("aggregator", RUN, None))
    robot.bus = bus
    bus.serve(keys.STATS, robot.stats, {dsi.STATS_DENSE, dsi.STATS_RAW})
    bus.serve(keys.MODEL, robot.model, {dsi.MODEL_QUERY})

    def state() -> str:
        h = hashlib.sha256(robot.agg.total.R.tobytes())
        h.update(repr((robot.agg.count, sorted(robot.seen))).encode())
        return h.hexdigest()

    bases = []
    for n, kind in ((5, dsi.STATS_RAW), (300, dsi.STATS_DENSE)):
        body = msgspec.to_builtins(_stats(n, n).to_message(seq=n), builtin_types=(bytes,))
        bases.append([1, kind, RUN, "dsi0", "aggregator", 0, 1, time.time_ns(), body])
    rng = random.Random(0)
    replies: dict[str, int] = {}
    before = state()
    for _ in range(600):
        env = list(rng.choice(bases))
        env[8] = _mutate_tree(env[8], rng) if rng.random() < 0.8 else env[8]
        out = bus.deliver(keys.STATS, msgpack.packb(env))
        renv, rbody = decode(out, max_bytes=len(out))
        code = getattr(rbody, "code", None)
        replies[code or renv.kind] = replies.get(code or renv.kind, 0) + 1
        now = state()
        if renv.kind == "error":
            assert code in ERROR_CODES and now == before, code
        elif not rbody.accepted:
            assert now == before  # a duplicate changes nothing
        before = now
    assert replies.get("invalid_body", 0) > 100 and replies.get("stats.ack", 0) > 0, replies


def test_centralised_reference_predicts_like_the_engines_acil(world):
    """The W the fleet is checked against is the experiment engine's ACIL on the same cut."""
    from agents.learning.analytic.acil import ACIL

    sc = _scenario(nodes=1, sessions=3, pattern=1, train_per_session=60, test_per_session=20)
    tasks, classes = world_tasks(world, "netvlad", patterns=(1,), sessions=3,
                                 train_per_session=60, test_per_session=20, seed=sc.seed)
    acil = ACIL(16, classes, gamma=sc.dsi.lam, form="closed")
    for t in tasks:
        acil.fit_task(t.X_train, t.y_train)
    pooled, tests = centralised(World(sc.world, seed=sc.seed), sc.dsi, sc.seed, [0, 1, 2])
    W = pooled.solve(sc.dsi.lam)
    for (X, y), t in zip(tests, tasks, strict=True):
        assert np.array_equal(np.argmax(X.astype(np.float64) @ W, axis=1),
                              np.asarray(acil.predict(t.X_test)).reshape(-1))
        assert np.array_equal(y, t.y_test[:, 0])
