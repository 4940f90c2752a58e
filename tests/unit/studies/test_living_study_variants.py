"""The living-fleet study's variants: name, seed, policy, strategy and learner set in the base
scenario's text, each one a valid scenario (issue 30: learners compared on the same seeds)."""

from __future__ import annotations

import pytest

from fleet import scenario
from studies.living.study import variant
from tests.helpers.paths import ROOT


def test_a_variant_sets_the_learner_and_stays_valid():
    base = (ROOT / "scenarios" / "fleet8.toml").read_text()
    for learner in ("memory", "paper"):
        text = variant(base, name="v", seed=2, policy="gossip", strategy="rr",
                       learner=learner)
        sc = scenario.parse(text, "v")
        assert (sc.seed, sc.living.policy, sc.living.strategy, sc.living.learner) == (
            2, "gossip", "rr", learner)
    again = variant(text, name="v", seed=2, policy="gossip", strategy="rr", learner="memory")
    assert again.count("learner =") == 1  # replaced, not added twice
    with pytest.raises(ValueError, match="policy"):
        variant("name = 'x'\nseed = 0\n", name="v", seed=0, policy="gossip", strategy="rr")
