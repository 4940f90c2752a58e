"""A package of plugins installed for a test: a real `.dist-info` folder (METADATA,
entry_points.txt) and its module on the path, so importlib.metadata discovers exactly what
pip would have installed; every registry rediscovers before and after."""

from __future__ import annotations

import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from agents.learning.analytic.dsi_learner import LEARNERS
from agents.learning.ccl.registry import STRATEGIES
from agents.peer_policy import POLICIES
from agents.plugins import DISABLE_ENV

MODULE = '''
import threading

import numpy as np
from agents.learning.ccl.base import PseudoSet, Strategy
from agents.learning.ccl.rr import RRStrategy
from agents.learning.analytic.dsi_learner import DsiLearner


class Margin(RRStrategy):
    name = "margin"

    def oversample(self, req):
        return req.oversample

    def score(self, P):
        top2 = np.sort(P, axis=1)[:, -2:]
        return -(top2[:, 1] - top2[:, 0])


class Raises(Strategy):
    name = "raises"

    def run(self, req, teacher):
        raise ZeroDivisionError("a bug of its own")


class TooMany(RRStrategy):
    name = "too-many"

    def run(self, req, teacher):
        ps = super().run(req, teacher)
        return ps.concat(ps)


class WrongShape(Strategy):
    name = "wrong-shape"

    def run(self, req, teacher):
        return np.zeros((3, 3))


class Hangs(RRStrategy):
    """Waits until the test releases it (or a minute), then answers as RR."""

    name = "hangs"
    release = threading.Event()

    def run(self, req, teacher):
        self.release.wait(60)
        return super().run(req, teacher)


class Misnamed(RRStrategy):
    name = "something-else"


def far(me, traveller, known, candidates):
    return max(candidates, key=lambda c: c.distance).peer


def nobody_in_range(me, traveller, known, candidates):
    return "r99"


class Half(DsiLearner):
    name = "half-ridge"

    def solve(self, stats, lam):
        return stats.solve(lam) / 2


class Flat(DsiLearner):
    name = "flat"

    def solve(self, stats, lam):
        return np.zeros(3)
'''
ENTRY_POINTS = """
[ccl_fleet.strategies]
margin = fake_plugins_mod:Margin
raises = fake_plugins_mod:Raises
too-many = fake_plugins_mod:TooMany
wrong-shape = fake_plugins_mod:WrongShape
hangs = fake_plugins_mod:Hangs
misnamed = fake_plugins_mod:Misnamed
rr = fake_plugins_mod:Margin
Bad_Name = fake_plugins_mod:Margin
gone = fake_plugins_mod_missing:Nothing

[ccl_fleet.policies]
far = fake_plugins_mod:far
nobody-in-range = fake_plugins_mod:nobody_in_range

[ccl_fleet.learners]
half-ridge = fake_plugins_mod:Half
flat = fake_plugins_mod:Flat
"""
REGISTRIES = (STRATEGIES, POLICIES, LEARNERS)


def install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """The package `fake-plugins` 1.2 installed while the generator is suspended."""
    site = tmp_path / "site"
    info = site / "fake_plugins-1.2.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-plugins\nVersion: 1.2\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    (site / "fake_plugins_mod.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    for r in REGISTRIES:
        r.reload()
    yield
    monkeypatch.undo()
    for r in REGISTRIES:
        r.reload()
