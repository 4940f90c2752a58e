"""Proportional set size (PSS) of a run's processes, sampled while it runs.

PSS (from /proc/<pid>/smaps_rollup) charges every shared page to the processes sharing it in
equal parts, so the PSS of all processes adds up to the memory they really take together —
unlike RSS, which counts a page shared by 64 robots 64 times.
"""

from __future__ import annotations

import os
import re
import threading
import time
from collections.abc import Callable

_PSS = re.compile(rb"^Pss:\s+(\d+) kB", re.M)


def pss_kb(pid: int) -> int | None:
    """PSS of one process in kB (None: gone, or not readable)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup", "rb") as fh:
            m = _PSS.search(fh.read())
    except OSError:
        return None
    return int(m.group(1)) if m else None


class PssSampler:
    """Samples the PSS of `pids()` (name -> pid) every `every_s` on a thread; keeps the peak."""

    def __init__(self, pids: Callable[[], dict[str, int]], every_s: float = 2.0) -> None:
        self.pids, self.every_s = pids, every_s
        # (seconds, processes, total kB, supervisor kB)
        self.samples: list[tuple[float, int, int, int]] = []
        self.peak_kb = 0
        self.peak_at: dict[str, int] = {}  # name -> kB at the peak
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="pss-sampler", daemon=True)

    def start(self) -> PssSampler:
        self._thread.start()
        return self

    def sample(self) -> None:
        now = {n: kb for n, pid in self.pids().items() if (kb := pss_kb(pid)) is not None}
        total = sum(now.values())
        self.samples.append((round(time.monotonic() - self._t0, 1), len(now), total,
                             now.get("supervisor", 0)))
        if total > self.peak_kb:
            self.peak_kb, self.peak_at = total, now

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.sample()
            except Exception:  # noqa: BLE001, S112 - a sample that fails is skipped
                continue

    def stop(self) -> dict[str, object]:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10)
        robots = {n: kb for n, kb in self.peak_at.items() if n not in ("supervisor", "zygote")}
        per = sorted(robots.values())
        return {
            "peak_total_pss_mb": round(self.peak_kb / 1024, 1),
            "peak_processes": len(self.peak_at),
            "robot_pss_mb_at_peak": {"min": round(per[0] / 1024, 1) if per else 0.0,
                                     "median": round(per[len(per) // 2] / 1024, 1) if per
                                     else 0.0, "max": round(per[-1] / 1024, 1) if per else 0.0,
                                     "mean": round(sum(per) / len(per) / 1024, 1) if per
                                     else 0.0},
            "supervisor_pss_mb_at_peak": round(self.peak_at.get("supervisor", 0) / 1024, 1),
            "zygote_pss_mb_at_peak": round(self.peak_at.get("zygote", 0) / 1024, 1),
            "samples": [list(s) for s in self.samples[:: max(1, len(self.samples) // 200)]],
            "samples_are": ["seconds", "processes", "total kB", "supervisor kB"],
            "growth": growth(self.samples),
            "every_s": self.every_s, "pid": os.getpid()}


def growth(samples: list[tuple[float, int, int, int]]) -> dict[str, float | None]:
    """How much the total PSS grew over the last three quarters of the run (in %, from the
    mean of the samples just after the quarter mark to the mean of the last twentieth),
    counting only the samples taken while all of the run's processes were up: a fleet that
    keeps a bounded memory stays flat after its warm-up."""
    most = max((s[1] for s in samples), default=0)
    samples = [s for s in samples if s[1] == most]  # while every process runs (not start-up
    # or shut-down, when some are not there yet or any more)
    if len(samples) < 8:
        return {"last_three_quarters_pct": None, "supervisor_pct": None}
    q = len(samples) // 4
    w = max(1, len(samples) // 20)
    at_q = samples[q: q + w]
    end = samples[-w:]

    def pct(i: int) -> float | None:
        a = sum(s[i] for s in at_q) / len(at_q)
        b = sum(s[i] for s in end) / len(end)
        return round(100 * (b - a) / a, 2) if a else None

    return {"last_three_quarters_pct": pct(2), "supervisor_pct": pct(3)}
