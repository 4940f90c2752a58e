"""Inline endpoints (Bus.serve(inline=True)): handled on zenoh's thread while the robot's
thread waits in spin_once, queued while it is busy, never beside the robot's own code; the
books are the same either way, and an inline handler may not query other robots."""

from __future__ import annotations

import threading
import time

import pytest

from bus_sim.zenoh_bus import ZenohBus
from protocol import keys
from protocol import messages as m
from recordings.ledger import Ledger
from tests.helpers.plain_zenoh import wait_until_served

KEY = keys.key("run1", "teacher1", keys.CLASSES)


class Teacher:
    """A bus serving `classes` inline, spun by a thread of its own (a robot's main loop)."""

    def __init__(self, bus: ZenohBus, handler=None) -> None:
        self.bus, self.threads, self.overlap = bus, [], []
        self.in_robot_code = threading.Event()
        bus.serve(keys.CLASSES, handler or self.classes, {m.CLASSES_QUERY}, inline=True)
        self._stop = threading.Event()
        self.busy = threading.Event()  # set: the robot's thread works outside spin_once
        self.spinner = threading.Thread(target=self._loop, daemon=True)
        self.spinner.start()

    def classes(self, env, body):
        self.threads.append(threading.get_ident())
        self.overlap.append(self.in_robot_code.is_set())
        return m.ClassesReply(classes=[1, 2, 3], num_classes=10)

    def _loop(self):
        while not self._stop.is_set():
            if self.busy.is_set():
                self.in_robot_code.set()
                time.sleep(0.3)  # the robot's own work, outside spin_once
                self.in_robot_code.clear()
                self.busy.clear()
            self.bus.spin_once(0.05)

    def stop(self):
        self._stop.set()
        self.spinner.join()


@pytest.fixture
def buses(hub, tmp_path):
    a = ZenohBus("run1", "student0", Ledger("student0", "run1", tmp_path), hub=hub)
    b = ZenohBus("run1", "teacher1", Ledger("teacher1", "run1", tmp_path), hub=hub)
    yield a, b
    a.close()
    b.close()


def test_idle_robot_answers_on_zenohs_thread_busy_robot_on_its_own(buses):
    a, b = buses
    t = Teacher(b)
    wait_until_served(a.session, KEY)
    for _ in range(5):
        _, reply = a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=5)
        assert reply.classes == [1, 2, 3]
    assert t.spinner.ident not in t.threads  # idle: answered inline, no hand-off
    t.busy.set()
    time.sleep(0.05)
    _, reply = a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=5)
    assert reply.classes == [1, 2, 3]
    assert t.threads[-1] == t.spinner.ident  # busy: queued, answered by the robot's thread
    assert not any(t.overlap)  # never beside the robot's own code
    t.stop()
    sa, sb = a.ledger.summary(), b.ledger.summary()
    assert sa["sent"] == sb["received"] and sb["sent"] == sa["received"]
    assert sb["sent"]["messages"] == 6


def test_an_inline_handler_that_queries_another_robot_is_refused(buses):
    a, b = buses

    def nested(env, body):
        b.request("student0", keys.CLASSES, m.ClassesQuery(), timeout=1)
        return m.ClassesReply(classes=[1], num_classes=10)

    t = Teacher(b, handler=nested)
    wait_until_served(a.session, KEY)
    with pytest.raises(Exception, match="may not query other robots"):
        a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=5)
    t.stop()


def test_a_failure_outside_the_handler_surfaces_on_the_robots_thread(buses, monkeypatch):
    a, b = buses
    b.serve(keys.CLASSES, lambda env, body: m.ClassesReply(classes=[1], num_classes=10),
            {m.CLASSES_QUERY}, inline=True)
    monkeypatch.setattr(b.ledger, "on_input", lambda *x: 1 / 0)
    errors: list[BaseException] = []

    def loop():
        try:
            for _ in range(100):
                b.spin_once(0.05)
        except ZeroDivisionError as e:
            errors.append(e)

    spinner = threading.Thread(target=loop)
    spinner.start()
    wait_until_served(a.session, KEY)
    with pytest.raises(Exception):  # noqa: B017 - no reply: the handling failed
        a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=1)
    spinner.join()
    assert errors, "the inline failure was swallowed on zenoh's thread"
