"""The science plan's `--strategies`: names built in or installed (plugins), every run of the
plan re-planned with them and named apart, so a resumed plan never takes one for another."""

from __future__ import annotations

import argparse

import pytest

from fleet.scenario import parse
from studies.ccl import science
from tests.helpers.fake_plugins import install


@pytest.fixture
def installed(tmp_path, monkeypatch):
    yield from install(tmp_path, monkeypatch)


def test_strategies_name_plugins_and_replan_every_run(installed) -> None:
    assert science._strategies("margin,rr,entropy") == ["margin", "rr", "entropy"]
    with pytest.raises(argparse.ArgumentTypeError, match="unknown strategy 'marjin'.*margin"):
        science._strategies("marjin,rr")
    with pytest.raises(argparse.ArgumentTypeError, match="distinct"):
        science._strategies("rr,rr")
    smoke = science.plan("smoke")
    mine = science.with_strategies(smoke, ["margin", "rr", "entropy"])
    assert len(mine) == len(smoke)
    assert all(s.strategies == ["margin", "rr", "entropy"] for s in mine)
    assert not {s.name for s in mine} & {s.name for s in smoke}  # named apart
    assert len({s.name for s in mine}) == len(mine)
    for spec in mine:
        sc = parse(science.scenario_text(spec))
        assert sc.sweep is not None and sc.sweep.strategies == ["margin", "rr", "entropy"]
    other = science.with_strategies(smoke, ["margin", "rr"])
    assert not {s.name for s in other} & {s.name for s in mine}
