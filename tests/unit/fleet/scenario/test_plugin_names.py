"""Plugin names in scenarios (fleet.scenario): a strategy, policy or learner installed as a
plugin validates like a built-in, an unknown one is refused listing both; a `fleet robot`
notes what it lacks; a teacher's typed refusal fails the run, naming the teacher."""

from __future__ import annotations

import json

import pytest

from fleet.modes.ccl.drive import record_stage
from fleet.run.context import RunState
from fleet.scenario import ScenarioError
from fleet.scenario.load import parse
from fleet.scenario.plugins import missing, used
from fleet.view.terminal import Progress
from protocol import messages as m
from tests.helpers.fake_plugins import install


@pytest.fixture
def installed(tmp_path, monkeypatch):
    yield from install(tmp_path, monkeypatch)


def test_a_scenario_names_plugins_and_its_errors_list_them(installed) -> None:
    sc = parse('name = "p"\n[sweep]\nstrategies = ["margin", "rr"]\nn = [2]\n')
    assert sc.sweep is not None and sc.sweep.strategies == ["margin", "rr"]
    with pytest.raises(ScenarioError) as e:
        parse('name = "p"\n[ccl]\nstrategy = "marjin"\n')
    text = str(e.value)
    assert "ccl.strategy (line 3)" in text and "unknown strategy 'marjin'" in text
    assert "built-in: us, rr" in text and "margin (fake-plugins 1.2)" in text
    living = parse('name = "l"\nmode = "living"\n[living]\npolicy = "far"\nstrategy = "margin"\n')
    assert living.living.policy == "far"
    with pytest.raises(ScenarioError, match="unknown policy 'near'.*far \\(fake-plugins 1.2\\)"):
        parse('name = "l"\nmode = "living"\n[living]\npolicy = "near"\n')
    assert parse('name = "d"\nmode = "dsi"\n[dsi]\nlearner = "half-ridge"\n').dsi.learner \
        == "half-ridge"
    with pytest.raises(ScenarioError, match="unknown learner 'lasso'"):
        parse('name = "d"\nmode = "dsi"\n[dsi]\nlearner = "lasso"\n')
    lacking: set[str] = set()  # a robot that only serves: noted, not refused
    parse('name = "p"\n[ccl]\nstrategy = "marjin"\n', lacking=lacking)
    assert lacking == {"marjin"}


def test_a_run_records_its_plugins_and_a_replay_names_the_missing(installed) -> None:
    sc = parse('name = "p"\n[sweep]\nstrategies = ["margin", "rr"]\nn = [2]\n')
    rec = used(sc)
    assert rec == [{"kind": "strategy", "name": "margin", "package": "fake-plugins",
                    "version": "1.2"}]
    assert missing(json.dumps(rec)) == ([], [])
    other = [{**rec[0], "version": "1.1"}, {"kind": "learner", "name": "lasso",
                                           "package": "lasso-plugin", "version": "3"}]
    problems, notes = missing(json.dumps(other))
    assert problems == ["it needs the learner plugin 'lasso' (lasso-plugin 3), not installed "
                        "here: install lasso-plugin 3 and replay"]
    assert notes == ["note: strategy 'margin' was fake-plugins 1.1, here it is fake-plugins 1.2"]
    assert missing(None) == ([], []) and missing("{")[0]


def test_a_refused_program_fails_the_run_naming_the_teacher(tmp_path) -> None:
    state = RunState("r", tmp_path)
    progress = Progress(quiet=True)
    progress.start("r", ["student0", "teacher1", "teacher2"], 2)
    detail = "unknown_program: teacher1/program: unknown strategy 'margin'; built-in: us"
    report = m.stage_report(1, "teacher1", 0.1, 0.1, [1, 2], outcome=detail)
    row = record_stage(state, progress, report, None, student="student0")
    assert row["outcome"] == detail
    assert state.failures == [{"robot": "teacher1", "stage": 1, "error": detail}]
    ok = m.stage_report(2, "teacher2", 0.1, 0.1, [1, 2])
    record_stage(state, progress, ok, None)
    assert len(state.failures) == 1
    results = {"run_id": "r", "status": "failed", "stages": state.stages,
               "failures": state.failures, "ledger": {"total_messages": 0, "total_bytes": 0},
               "mcap": {"messages": 0, "bytes": 0}}
    progress.finish(results)  # the terminal says it too (quiet here)
