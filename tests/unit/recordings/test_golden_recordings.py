"""The golden recordings (recordings/golden/): one per golden scenario.

Replaying them under several torch CPU kernels is the process test
tests/process/test_golden_replay.py."""

from __future__ import annotations

from recordings.golden import GOLDEN

GOLDENS = sorted(GOLDEN.glob("*.mcap"))


def test_every_golden_scenario_has_its_recording():
    assert {p.stem for p in GOLDEN.glob("*.toml")} == {p.stem for p in GOLDENS}

