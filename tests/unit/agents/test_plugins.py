"""Plugins (agents.plugins): entry-point discovery of strategies, policies and learners, the
names and versions they carry, and a teacher containing a plugin that fails (the package
`fake-plugins` of tests/helpers/fake_plugins.py, installed as a real dist-info folder)."""

from __future__ import annotations

import time

import msgspec
import numpy as np
import pytest

from agents.learning.analytic.dsi_learner import LEARNERS, LearnerFailed, solve
from agents.learning.analytic.statistics import Statistics
from agents.learning.ccl.base import ProgramRequest, TeacherState
from agents.learning.ccl.features import to_rrf
from agents.learning.ccl.registry import STRATEGIES, ProgramFailed, run_program
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.ccl.wire import WireEncoding
from agents.learning.mlp import TrainConfig, train_supervised
from agents.peer_policy import POLICIES, Candidate, PolicyFailed, choose
from agents.plugins import DISABLE_ENV, UnknownPlugin
from agents.teacher_endpoints import TeacherEndpoints, advertised, program_query
from protocol import messages as m
from protocol.ccl import PseudoReply
from protocol.envelope import Envelope, ProtocolError
from protocol.status import StatusReply
from tests.helpers.fake_plugins import install

C = 25  # a 5 x 5 grid of places
CLASSES = np.array([2, 5, 11, 17])


@pytest.fixture
def installed(tmp_path, monkeypatch):
    yield from install(tmp_path, monkeypatch)


@pytest.fixture(scope="module")
def teacher() -> TeacherState:
    sessions, _ = synthetic_sessions(C, 1, 12, seed=0)
    X, y = sessions[0]
    keep = np.isin(y, CLASSES)
    X, y = to_rrf(X[keep], 10), y[keep]
    model = train_supervised(X, y, C, seed=0, config=TrainConfig(hidden=32, steps=40))
    return TeacherState(model, CLASSES, C)


def _ask(endpoints: TeacherEndpoints, strategy: str, n: int = 3) -> m.Body:
    body = program_query(ProgramRequest(strategy, n, seed=1), WireEncoding())
    env = Envelope(1, "program.query", "r", "student0", "teacher1", 0, 1, 0, msgspec.Raw(b""))
    return endpoints.program(env, body)


def test_discovery_names_versions_and_what_is_kept_out(installed) -> None:
    ps = STRATEGIES.plugins()
    assert list(ps)[:12] == ["us", "rr", "entropy", "replay", "prior", "mixup", "boundary",
                             "ccrr", "mixup-rr", "mixup-entropy", "prior-rr", "prior-entropy"]
    assert all(p.builtin for p in list(ps.values())[:12])
    margin = STRATEGIES.info("margin")
    assert (margin.package, margin.version, margin.builtin) == ("fake-plugins", "1.2", False)
    assert margin.label() == "margin (fake-plugins 1.2)"
    broken = STRATEGIES.broken()
    assert set(broken) == {"misnamed", "rr", "Bad_Name", "gone"}
    assert "calls itself 'something-else'" in broken["misnamed"]
    assert "is a built-in strategy" in broken["rr"]
    assert "1-32 characters" in broken["Bad_Name"]
    assert "ModuleNotFoundError" in broken["gone"]
    assert STRATEGIES.get("rr").__class__.__name__ == "RRStrategy"  # the built-in kept
    with pytest.raises(UnknownPlugin) as e:
        STRATEGIES.get("gone")
    assert "installed but kept out" in str(e.value)
    assert "margin (fake-plugins 1.2)" in str(e.value)
    assert POLICIES.names() == ["traveller", "gossip", "novelty", "far", "nobody-in-range"]
    learners = LEARNERS.plugins()  # the built-ins, then the installed by name
    assert [n for n, p in learners.items() if not p.builtin] == ["flat", "half-ridge"]
    assert list(learners)[0] == "ridge" and list(learners)[-2:] == ["flat", "half-ridge"]


def test_disabled_plugins_leave_the_built_ins(installed, monkeypatch) -> None:
    monkeypatch.setenv(DISABLE_ENV, "1")
    STRATEGIES.reload()
    assert len(STRATEGIES.names()) == 12 and not STRATEGIES.has("margin")
    # the refusal says why there is nothing installed, so it does not read as a failed install
    assert STRATEGIES.unknown("margin").endswith(
        "installed plugins (ccl_fleet.strategies): none (FLEET_DISABLE_PLUGINS is set: no "
        "installed plugin is loaded)")


def test_a_plugin_strategy_runs_like_a_built_in(installed, teacher) -> None:
    ps = run_program(ProgramRequest("margin", 4, seed=2), teacher)
    assert ps.per_class() == {int(c): 4 for c in CLASSES} and ps.x_khot.shape == (16, 10)
    reply = _ask(TeacherEndpoints(lambda: teacher), "margin", 4)
    assert isinstance(reply, PseudoReply) and sum(reply.pseudo.khot_counts) == 16


@pytest.mark.parametrize(("strategy", "why"), [
    ("raises", "raised ZeroDivisionError: a bug of its own"),
    ("too-many", "answered 24 rows; at most n x classes = 3 x 4 = 12"),
    ("wrong-shape", "answered a ndarray, not a PseudoSet"),
])
def test_a_failing_plugin_is_answered_as_a_typed_error_and_the_teacher_serves_on(
        installed, teacher, strategy: str, why: str) -> None:
    endpoints = TeacherEndpoints(lambda: teacher)
    with pytest.raises(ProgramFailed, match=why):
        run_program(ProgramRequest(strategy, 3, seed=1), teacher)
    with pytest.raises(ProtocolError) as e:
        _ask(endpoints, strategy)
    assert e.value.code == "program_failed"
    assert f"strategy {strategy} (fake-plugins 1.2)" in e.value.detail and why in e.value.detail
    assert isinstance(_ask(endpoints, "rr"), PseudoReply)  # the same endpoints keep serving


def test_a_plugin_that_hangs_is_answered_timed_out_and_the_teacher_serves_on(
        installed, teacher) -> None:
    """The teacher's deadline: past it a typed error; the stuck thread is left behind (Python
    cannot stop it) and counted; while too many are, plugins are refused without a start."""
    endpoints = TeacherEndpoints(lambda: teacher, deadline_s=0.3)
    assert endpoints.plugins is not None
    endpoints.plugins.max_stuck = 2
    hangs = type(STRATEGIES.get("hangs"))
    try:
        for left in (1, 2):
            t0 = time.monotonic()
            with pytest.raises(ProtocolError) as e:
                _ask(endpoints, "hangs")
            assert 0.3 <= time.monotonic() - t0 < 5
            assert e.value.code == "program_failed"
            assert "strategy hangs (fake-plugins 1.2) timed out: no answer within 0.3 s" \
                in e.value.detail
            assert len(endpoints.plugins.stuck) == left
        assert isinstance(_ask(endpoints, "rr"), PseudoReply)  # built-ins: never refused
        with pytest.raises(ProtocolError, match="not started: 2 plugin programs"):
            _ask(endpoints, "margin")
    finally:
        hangs.release.set()  # the stuck threads end: their answers are dropped
    deadline = time.monotonic() + 10
    while endpoints.plugins.stuck and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not endpoints.plugins.stuck
    assert isinstance(_ask(endpoints, "margin", 4), PseudoReply)  # plugins run again
    hangs.release.clear()


def test_a_teacher_without_the_strategy_refuses_it_as_unknown_program(teacher) -> None:
    STRATEGIES.reload()  # this environment: no fake-plugins
    with pytest.raises(ProtocolError) as e:
        _ask(TeacherEndpoints(lambda: teacher), "margin")
    assert e.value.code == "unknown_program" and "unknown strategy 'margin'" in e.value.detail
    assert "unknown_program" in m.ERROR_CODES and "program_failed" in m.ERROR_CODES


def test_status_advertises_every_strategy_with_its_version(installed) -> None:
    got = {(s.name, s.version) for s in advertised()}
    assert ("margin", "1.2") in got and ("raises", "1.2") in got
    assert {s.name for s in advertised()} >= {"rr", "entropy", "us"}
    reply = StatusReply(robot="teacher1", run="r", role="teacher", index=1, session="d",
                        scenario=0, seed=0, plan="0" * 32, service=False, host="h", pid=1,
                        log_dir="/", endpoints=[], strategies=advertised())
    back = msgspec.msgpack.decode(msgspec.msgpack.encode(reply), type=StatusReply)
    assert [s.name for s in back.strategies] == [s.name for s in advertised()]


def test_a_plugin_policy_chooses_and_a_wrong_choice_names_it(installed) -> None:
    cands = [Candidate("r01", 10.0, frozenset({1})), Candidate("r02", 30.0, frozenset({2}))]
    assert choose("far", "r00", "r00", frozenset(), cands) == "r02"
    assert choose("gossip", "r00", "r00", frozenset(), cands) == "r01"
    with pytest.raises(PolicyFailed, match=r"nobody-in-range \(fake-plugins 1.2\) chose 'r99'"):
        choose("nobody-in-range", "r00", "r00", frozenset(), cands)


def test_a_plugin_learner_solves_from_the_statistics_and_a_bad_one_is_named(installed) -> None:
    rng = np.random.default_rng(0)
    stats = Statistics(6, 3).update(rng.normal(size=(40, 6)), np.eye(3)[rng.integers(0, 3, 40)])
    ridge = solve("ridge", stats, 1.0)
    np.testing.assert_array_equal(ridge, stats.solve(1.0))  # the built-in: Appendix A as before
    np.testing.assert_allclose(solve("half-ridge", stats, 1.0), ridge / 2)
    with pytest.raises(LearnerFailed, match=r"flat \(fake-plugins 1.2\) answered float64 \(3,\)"):
        solve("flat", stats, 1.0)
