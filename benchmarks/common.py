"""Helpers the benchmarks share: load, percentiles, rows, child processes, raw zenoh sides."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import zenoh

from recordings.ledger import Ledger

REPO = Path(__file__).resolve().parents[1]
# The bus's get options, on the raw side too: msgpack, congestion control BLOCK, no consolidation.
ENCODING = zenoh.Encoding("application/msgpack")
BLOCK = zenoh.CongestionControl.BLOCK
NO_CONSOLIDATION = zenoh.ConsolidationMode.NONE
RAW_CONFIG = "bench/raw/config"  # sets the raw server's reply size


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
    """A fresh interpreter (never a fork: zenoh sessions must not cross a fork) in the repo,
    where `-m benchmarks.<name>` finds this package (`python -m` puts the folder first)."""
    return subprocess.Popen([sys.executable, *args], cwd=REPO, text=True,
                            **kw)  # type: ignore[call-overload]


def random_probs(rng: np.random.Generator, n: int, classes: int) -> np.ndarray:
    """n random class-probability rows (softmax of 3 x standard normal logits), float32."""
    z = 3 * rng.standard_normal((n, classes))
    P = np.exp(z - z.max(1, keepdims=True))
    return (P / P.sum(1, keepdims=True)).astype(np.float32)


class RawServer:
    """The raw zenoh side of a server robot: each query's payload read and answered with bytes
    of the size the client set on RAW_CONFIG (the agent's reply size, measured)."""

    def __init__(self) -> None:
        self.reply = b""

    def answer(self, q: zenoh.Query, key: str) -> None:
        q.payload.to_bytes()  # the agent side reads every request too
        q.reply(key, self.reply, encoding=ENCODING)
        q.drop()

    def configure(self, q: zenoh.Query) -> None:
        self.reply = b"\x01" * int(q.payload.to_bytes())
        q.reply(RAW_CONFIG, b"ok")
        q.drop()

    def declare(self, session: zenoh.Session, key: str) -> list[zenoh.Queryable]:
        """Answer on `key` and take the reply size on RAW_CONFIG; undeclare them when done."""
        return [session.declare_queryable(key, partial(self.answer, key=key)),
                session.declare_queryable(RAW_CONFIG, self.configure)]


def raw_get(session: zenoh.Session, key: str, payload: bytes,
            timeout: float = 5.0) -> zenoh.Handler[zenoh.Reply]:
    """A raw zenoh get with the bus's options."""
    return session.get(key, payload=payload, encoding=ENCODING, timeout=timeout,
                       congestion_control=BLOCK, consolidation=NO_CONSOLIDATION)


def first_reply(replies: zenoh.Handler[zenoh.Reply]) -> list[bytes]:
    """What ZenohBus does with a get's replies: the first answer, as soon as it arrives."""
    for r in replies:
        if r.ok is not None:
            return [r.ok.payload.to_bytes()]
    return []


def mean_sizes(ledger: Ledger) -> tuple[float, float]:
    """Mean bytes of the messages a ledger counted as sent and as received."""
    return (ledger.sent["bytes"] / ledger.sent["messages"],
            ledger.received["bytes"] / ledger.received["messages"])


def match_raw_sizes(session: zenoh.Session, ledger: Ledger) -> tuple[bytes, int]:
    """Set the raw server's reply to the agent's mean reply size (its ledger, after a warm-up);
    returns a raw request of the agent's mean request size, and the reply size."""
    req, rep = (round(x) for x in mean_sizes(ledger))
    configure_raw(session, rep)
    return b"\x01" * req, rep


def configure_raw(session: zenoh.Session, reply_bytes: int) -> None:
    """Make the raw servers answer `reply_bytes` bytes."""
    list(session.get(RAW_CONFIG, payload=str(reply_bytes).encode(), timeout=5))
