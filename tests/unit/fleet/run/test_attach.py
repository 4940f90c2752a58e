"""`fleet up --connect` counts a plan robot as missing (and spawns it) only after every way of
seeing it said no: one liveliness query that comes back without a token that is up must not
start a second robot under the same id (it refuses, IdInUse, and the run fails)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from fleet.run import attach
from fleet.run.presence import Ready


class FakeSession:
    def __init__(self) -> None:
        self.gets: list[str] = []

    def get(self, key: str, **_: object) -> list[object]:
        self.gets.append(key)
        return []  # nobody answers the status query


class FakeBus:
    def __init__(self, answers: list[bool]) -> None:
        self.answers, self.asked = list(answers), 0
        self.session = FakeSession()

    def peer_alive(self, robot: str, endpoint: str = "alive") -> bool:
        if endpoint != "alive":
            return False  # nobody is preparing
        self.asked += 1
        return self.answers.pop(0) if self.answers else False


def fake_run(answers: list[bool], ready: set[str] = frozenset()) -> SimpleNamespace:
    r = Ready()
    for robot in ready:
        r.on_change(robot, True)
    return SimpleNamespace(hub=SimpleNamespace(bus=FakeBus(answers)), ready=r, run_id="r1")


@pytest.fixture(autouse=True)
def no_wait(monkeypatch):
    monkeypatch.setattr(attach, "ALIVE_RETRY_S", 0.0)


def test_a_liveliness_query_that_misses_the_token_once_does_not_count():
    run = fake_run([False, True])
    assert attach.Attach("tcp/127.0.0.1:7447")._alive(run, "teacher3")
    assert run.hub.bus.asked == 2 and run.hub.bus.session.gets == []


def test_the_supervisors_liveliness_subscriber_counts_too():
    run = fake_run([False] * 9, ready={"teacher3"})
    assert attach.Attach("tcp/127.0.0.1:7447")._alive(run, "teacher3")


def test_missing_only_after_every_ask_and_a_status_query_said_no():
    run = fake_run([False] * 9)
    assert not attach.Attach("tcp/127.0.0.1:7447")._alive(run, "teacher3")
    assert run.hub.bus.asked == attach.ALIVE_ASKS
    assert run.hub.bus.session.gets == ["fleet/r1/teacher3/status"]
