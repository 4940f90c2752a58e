"""Studies that run many fleets and report on them (outside the installed package)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]  # the repository the studies read: scenarios/, docs/


def load_average() -> str:
    """The 1/5/15-minute load average, as `uptime` prints it."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())
