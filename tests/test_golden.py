"""Replay every golden recording: anything that changes what crosses the bus fails here."""

from __future__ import annotations

import pytest

from recordings.golden import GOLDEN, MAX_BYTES
from tests.fleet_helpers import run_fleet

GOLDENS = sorted(GOLDEN.glob("*.mcap"))


def test_every_golden_scenario_has_its_recording():
    assert {p.stem for p in GOLDEN.glob("*.toml")} == {p.stem for p in GOLDENS}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("mcap", GOLDENS, ids=[p.stem for p in GOLDENS])
def test_golden_replays_identically(mcap, tmp_path):
    assert mcap.stat().st_size < MAX_BYTES
    proc = run_fleet("replay", str(mcap), "--out", str(tmp_path / "replay"), "--quiet")
    assert proc.returncode == 0, (
        f"{mcap.name} no longer replays: what crosses the bus changed.\n{proc.stderr[-3000:]}\n"
        "If the change is intended, re-record with `python -m recordings.golden` "
        "(docs/recordings.md).")
