"""Where things are, for a test at any depth under tests/: the repository root, tests/data."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # tests/helpers/paths.py -> the repository
DATA = ROOT / "tests" / "data"
