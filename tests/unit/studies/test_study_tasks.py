"""Each study's engine tasks: which run folders a plan started again skips, and the tasks a
plan is made of (names, folders)."""

from __future__ import annotations

import json

import pytest

from studies.ccl import distill_steps, science
from studies.dsi import runs_table
from studies.living import study


def test_living_and_dsi_runs_are_reused_only_when_ok_and_of_the_same_scenario(tmp_path) -> None:
    run = tmp_path / "r"
    run.mkdir()
    (run / "scenario.toml").write_text("seed = 1\n")
    assert not study.finished(run, "seed = 1\n")  # no results.json
    (run / "results.json").write_text(json.dumps({"status": "failed"}))
    assert not study.finished(run, "seed = 1\n")
    (run / "results.json").write_text(json.dumps({"status": "ok"}))
    assert study.finished(run, "seed = 1\n")
    assert not study.finished(run, "seed = 2\n")  # another scenario: run again
    (run / "results.json").write_text("{not json")
    assert not study.finished(run, "seed = 1\n")
    (run / "results.json").write_text(json.dumps({"status": "ok"}))
    assert not runs_table.finished(run, "seed = 1\n")  # the DSI table needs its audit too
    (run / "privacy_audit.txt").write_text("privacy audit: PASSED\n")
    assert runs_table.finished(run, "seed = 1\n")


def test_a_science_task_carries_its_scenario_and_the_siblings_references(tmp_path) -> None:
    spec = science.plan("smoke")[0]
    sib = science.RunSpec("default", "rrf-100", spec.seed, ["us"], [1], [0], part="-x")
    (tmp_path / sib.name).mkdir()
    (tmp_path / sib.name / "stage_refs.json").write_text(json.dumps({"0": [{"stage": 0}]}))
    t = science.task(spec, tmp_path)
    assert t.name == spec.name and t.dest == tmp_path / spec.name and t.fn is science.run_task
    name, text, scenarios, known = t.args
    assert text == science.scenario_text(spec) and scenarios == [0]
    assert known == {"0": [{"stage": 0}]}  # computed once per (level, variant, seed, j)
    assert not t.is_done()


def test_distill_steps_one_budget_needs_its_output_file(capsys) -> None:
    # `--one` is what a budget's task starts on its worker; without --json: a usage error.
    with pytest.raises(SystemExit) as e:
        distill_steps.main(["--one", "10"])
    assert e.value.code == 2 and "--one needs --json" in capsys.readouterr().err
