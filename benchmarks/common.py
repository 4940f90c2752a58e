"""Helpers the benchmarks share: load average, percentiles, result rows, child processes."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Row:
    """One line of the `python -m benchmarks` table: a metric next to its same-run baseline."""

    name: str
    metric: str
    value: float
    baseline: float | None = None
    unit: str = ""
    baseline_name: str = ""

    @property
    def ratio(self) -> float | None:
        if self.baseline in (None, 0):
            return None
        return self.value / self.baseline


def load() -> str:
    """The 1/5/15-minute load average, as `uptime` prints it."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def p90(xs: Sequence[float]) -> float:
    """The 90th percentile (linear interpolation, as numpy's default)."""
    s = sorted(xs)
    if not s:
        raise ValueError("p90 of nothing")
    pos = 0.9 * (len(s) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(s) - 1)
    return float(s[lo] + (s[hi] - s[lo]) * (pos - lo))


def python(args: Sequence[str], **kw: object) -> subprocess.Popen[str]:
    """A fresh interpreter (never a fork: zenoh sessions must not cross a fork) in the repo."""
    env = dict(os.environ)
    # After any PYTHONPATH the caller set, so that `benchmarks` is importable in the child.
    env["PYTHONPATH"] = os.pathsep.join(p for p in (env.get("PYTHONPATH"), str(REPO)) if p)
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, text=True,
                            **kw)  # type: ignore[call-overload]
