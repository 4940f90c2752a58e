"""The wireless link of one encounter, in virtual time: bandwidth, latency, loss, a window.

A message of b bytes takes `latency + 8 b / bandwidth` seconds of virtual time; a message
that would end after the window closes is not delivered (and nothing after it is); a message
is lost with probability `loss` (drawn from the encounter's seeded generator) and the
exchange is retried up to `retries` times, waiting `backoff * 2**(attempt-1)` before attempt
`attempt`. Nothing sleeps: virtual time only decides what arrives. The link itself is the
protocol's `Link` (0 bandwidth or window = unlimited), as the encounter message carries it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from protocol.messages import Link, checked


class WindowClosed(Exception):
    """The robots are out of range: nothing more is delivered in this encounter."""


class Lost(Exception):
    """Every attempt of an exchange was lost."""


@dataclass
class LinkSession:
    """One encounter's link: its virtual clock and what it delivered.

    `bandwidth_bps` and `window_s` are the link's, with unlimited (0) as infinity.
    """

    spec: Link
    seed: int
    t: float = 0.0
    bytes_delivered: int = 0
    messages_delivered: int = 0
    messages_lost: int = 0
    retries_used: int = 0
    closed: bool = False
    bandwidth_bps: float = field(init=False)
    window_s: float = field(init=False)
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.spec = checked(self.spec)  # ValueError names the field out of range
        self.bandwidth_bps = self.spec.bandwidth_bps or math.inf
        self.window_s = self.spec.window_s or math.inf
        self._rng = np.random.default_rng(self.seed)

    @property
    def ideal(self) -> bool:
        return (math.isinf(self.bandwidth_bps) and self.spec.latency_s == 0
                and self.spec.loss == 0 and math.isinf(self.window_s))

    def capacity_bytes(self) -> float:
        """Bytes that fit in the window at full rate (an upper bound on delivery)."""
        return self.window_s * self.bandwidth_bps / 8

    def transfer(self, nbytes: int) -> bool:
        """One transmission attempt; True if it arrived. Raises WindowClosed past the window."""
        if self.closed:
            raise WindowClosed(f"window of {self.window_s:g} s closed")
        dt = self.spec.latency_s + 8.0 * nbytes / self.bandwidth_bps
        if self.t + dt > self.window_s:
            self.t = self.window_s
            self.closed = True
            raise WindowClosed(f"a {nbytes}-byte message does not fit in what is left of the "
                               f"{self.window_s:g} s window")
        self.t += dt
        if self.spec.loss and self._rng.random() < self.spec.loss:
            self.messages_lost += 1
            return False
        self.bytes_delivered += nbytes
        self.messages_delivered += 1
        return True

    def backoff(self, attempt: int) -> None:
        self.retries_used += 1
        self.t += self.spec.backoff_s * 2 ** (attempt - 1)

    def report(self) -> dict[str, float | int | bool | None]:
        def finite(v: float) -> float | None:  # JSON has no infinity: None = unlimited
            return None if math.isinf(v) else v

        return {"window_s": finite(self.window_s),
                "bandwidth_bps": finite(self.bandwidth_bps),
                "latency_s": self.spec.latency_s, "loss": self.spec.loss,
                "bytes_delivered": self.bytes_delivered,
                "messages_delivered": self.messages_delivered,
                "messages_lost": self.messages_lost, "retries": self.retries_used,
                "virtual_time_s": round(self.t, 6), "window_closed": self.closed}
