"""docs/architecture.md: every file its tables and traces name exists, every folder of fleet/
is described, and fleet/ keeps at most 12 modules at its top level."""

from __future__ import annotations

import re

from tests.helpers.paths import ROOT

DOC = (ROOT / "docs" / "architecture.md").read_text()


def test_every_named_file_exists():
    named = set(re.findall(r"`((?:[a-z_]+/)+[a-z_]+\.py)", DOC))
    assert len(named) > 30  # the four traces and the tables name files by path
    missing = sorted(p for p in named if not (ROOT / p).is_file())
    assert not missing, f"docs/architecture.md names files that do not exist: {missing}"


def test_every_folder_of_fleet_is_described():
    folders = sorted(p.name for p in (ROOT / "fleet").iterdir()
                     if p.is_dir() and (p / "__init__.py").is_file())
    assert {"cli", "run", "modes", "deploy", "scenario", "view", "replay"} <= set(folders)
    undescribed = [f for f in folders if f"`fleet/{f}/`" not in DOC]
    assert not undescribed, f"fleet/ folders missing from docs/architecture.md: {undescribed}"


def test_fleet_top_level_is_small():
    modules = [p for p in (ROOT / "fleet").iterdir() if p.suffix == ".py"]
    assert len(modules) <= 12, sorted(p.name for p in modules)


def test_the_four_traces_are_there():
    for trace in ("a student meets a teacher", "a teacher serves a query",
                  "where a message's bytes are counted and written",
                  "a scenario becomes processes"):
        assert "## Trace" in DOC and trace in DOC.lower(), trace
