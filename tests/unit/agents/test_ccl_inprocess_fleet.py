"""A whole CCL fleet in one process on the in-process bus (bus_sim.inbox_bus): the real
StudentRobot and TeacherRobots, each on its own thread, driven as the supervisor drives them.
Their stage reports equal the in-process engine's rows exactly: one encounter, two
transports."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from agents.config import LearningConfig, RobotConfig
from agents.experience import LazySessions
from agents.learning.ccl.experiment import run_condition, session_index
from agents.run import role_class
from bus_sim.bus import BusUnavailable
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.world import World, WorldConfig
from protocol import keys
from protocol import messages as m
from recordings.ledger import Ledger

RUN = "inproc"
SCENARIO = 1
LEARNING = LearningConfig(hidden=32)
WORLD = WorldConfig()
IDS = ["student0", "teacher1", "teacher2", "teacher3"]


@pytest.fixture(scope="module")
def fleet():
    torch.set_num_threads(1)  # robots train on their own threads; keep every thread at one
    world = World(WORLD, seed=0)
    net = InboxNetwork()
    sup = InboxBus(RUN, "supervisor", Ledger("supervisor", RUN, None), network=net)
    alive: set[str] = set()
    sup.watch_alive(lambda robot, up: (alive.add if up else alive.discard)(robot))
    robots, threads = [], []
    for i, rid in enumerate(IDS):
        date = world.training_dates[session_index(i, SCENARIO, len(world.training_dates))]
        cfg = RobotConfig(run=RUN, robot=rid, role="student" if i == 0 else "teacher", index=i,
                          hub="in-process", out_dir="", seed=0, session=date,
                          scenario=SCENARIO, world=WORLD.model_dump(mode="json"),
                          learning=LEARNING)
        bus = InboxBus(RUN, rid, Ledger(rid, RUN, None), network=net)
        robot = role_class(cfg.role)(cfg, bus)
        robots.append(robot)
        threads.append(threading.Thread(target=robot.run, name=rid, daemon=True))
        threads[-1].start()
    deadline = time.monotonic() + 300
    while set(IDS) - alive and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not set(IDS) - alive, f"not alive: {set(IDS) - alive}"
    yield world, sup, robots
    for rid in IDS:
        sup.request(rid, keys.CONTROL, m.Shutdown(reason="done"), timeout=30)
    for t in threads:
        t.join(30)
        assert not t.is_alive()
    for r in robots:
        r.bus.close()
    assert alive == set()  # every robot's presence ended with its bus
    sup.close()


def _condition(sup: InboxBus, strategy: str, n: int) -> list[m.StageReport]:
    reports = []
    for stage in range(len(IDS)):
        sup.stage = stage
        body: m.Body = (m.Evaluate(stage=0, strategy=strategy) if stage == 0 else
                        m.Encounter(teacher=IDS[stage], stage=stage, strategy=strategy, n=n,
                                    p_enc="f16", x_dense="f16", p_k=10, link=None,
                                    budget_aware=False, duplicate=False))
        _, rep = sup.request("student0", keys.CONTROL, body, timeout=300)
        assert isinstance(rep, m.StageReport) and rep.outcome == "ok"
        reports.append(rep)
    return reports


@pytest.mark.parametrize("strategy", ["rr", "prior", "replay"])
def test_robots_on_the_inbox_bus_give_the_engines_numbers(fleet, strategy):
    world, sup, _ = fleet
    reports = _condition(sup, strategy, n=2)
    rows = run_condition(LazySessions(world), world.features(world.test_date),
                         world.num_classes, strategy, 2, SCENARIO, seed=0,
                         config=LEARNING.experiment_config())
    assert len(rows) == len(reports) == 4
    for row, rep in zip(rows, reports, strict=True):
        got = (rep.stage, rep.accuracy, rep.macro_accuracy, rep.pseudo_samples,
               rep.payload_bytes, rep.query_bytes, rep.self_samples, rep.teacher_queries,
               len(rep.known_classes))
        want = (row["stage"], row["accuracy"], row["macro_accuracy"], row["pseudo_samples"],
                row["bytes"], row["query_bytes"], row["self_samples"], row["teacher_queries"],
                row["known_classes"])
        assert got == want, strategy
    assert reports[-1].payload_bytes > 0


def test_every_message_is_counted_once_on_each_side(fleet):
    _, sup, robots = fleet
    sup.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=30)
    buses = [sup] + [r.bus for r in robots]
    sent = sum(b.ledger.sent["messages"] for b in buses)
    received = sum(b.ledger.received["messages"] for b in buses)
    assert sent == received > 0
    assert sum(b.ledger.sent["bytes"] for b in buses) == sum(
        b.ledger.received["bytes"] for b in buses)


def test_a_robot_nobody_serves_is_unavailable(fleet):
    _, sup, _ = fleet
    with pytest.raises(BusUnavailable):
        sup.request("teacher9", keys.CONTROL, m.Shutdown(reason="x"), timeout=1)


def test_a_query_not_handled_in_time_is_unavailable_and_a_late_answer_dropped():
    net = InboxNetwork()
    a = InboxBus(RUN, "asker", Ledger("asker", RUN, None), network=net)
    b = InboxBus(RUN, "server", Ledger("server", RUN, None), network=net)
    b.serve(keys.CLASSES, lambda env, body: m.ClassesReply(classes=[1], num_classes=2),
            {m.CLASSES_QUERY})
    with pytest.raises(BusUnavailable):  # nobody spins the server's inbox
        a.request("server", keys.CLASSES, m.ClassesQuery(), timeout=0.2)
    assert b.spin_once(0.1)  # handled late: its answer goes nowhere
    stop = threading.Event()
    t = threading.Thread(target=lambda: [b.spin_once(0.05) for _ in iter(stop.is_set, True)])
    t.start()
    try:
        _, reply = a.request("server", keys.CLASSES, m.ClassesQuery(), timeout=10)
        assert reply == m.ClassesReply(classes=[1], num_classes=2)
    finally:
        stop.set()
        t.join()
    b.close()
    with pytest.raises(BusUnavailable):  # gone: its key is served by nobody
        a.request("server", keys.CLASSES, m.ClassesQuery(), timeout=10)
    a.close()
