"""The link model in virtual time: capacity, latency, loss and retries, deterministic."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus_sim.link import LinkSession, WindowClosed
from protocol.messages import Link


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(1, 30_000), min_size=1, max_size=60), st.floats(0, 0.9),
       st.integers(0, 2**31))
def test_64kbit_10s_never_delivers_more_than_80000_bytes(sizes, loss, seed):
    link = LinkSession(Link(bandwidth_bps=64_000, latency_s=0.05, loss=loss, window_s=10),
                       seed=seed)
    for n in sizes:
        try:
            link.transfer(n)
        except WindowClosed:
            break
    assert link.bytes_delivered <= 80_000
    assert link.t <= 10.0 + 1e-9


def test_transfer_time_is_latency_plus_bits_over_bandwidth():
    link = LinkSession(Link(bandwidth_bps=8000, latency_s=0.5, window_s=100), seed=0)
    assert link.transfer(1000)  # 0.5 + 8000/8000 = 1.5 s
    assert link.t == pytest.approx(1.5)
    link.backoff(1)
    link.backoff(2)  # waits 0.5, then 1.0
    assert link.t == pytest.approx(3.0) and link.retries_used == 2


def test_a_message_past_the_window_is_not_delivered_and_nothing_after_it():
    link = LinkSession(Link(bandwidth_bps=8000, window_s=2), seed=0)
    assert link.transfer(1000)
    with pytest.raises(WindowClosed):
        link.transfer(1001)  # would end at 2.001 s
    with pytest.raises(WindowClosed):
        link.transfer(1)
    assert link.bytes_delivered == 1000 and link.report()["window_closed"]


def test_loss_is_deterministic_from_the_seed_and_near_its_rate():
    def run(seed):
        link = LinkSession(Link(loss=0.3), seed=seed)
        return [link.transfer(10) for _ in range(2000)]

    a, b = run(7), run(7)
    assert a == b and a != run(8)
    assert 0.25 < 1 - sum(a) / len(a) < 0.35


def test_ideal_link_and_bad_links():
    ideal = LinkSession(Link(), seed=0)  # 0 bandwidth and window: unlimited
    assert ideal.ideal and math.isinf(ideal.capacity_bytes())
    assert ideal.report()["bandwidth_bps"] is None and ideal.report()["window_s"] is None
    for bad in (dict(loss=1.0), dict(latency_s=-1), dict(retries=-1), dict(window_s=math.inf),
                dict(bandwidth_bps=math.nan), dict(backoff_s=61)):
        with pytest.raises(ValueError, match="Expected"):
            LinkSession(Link(**bad), seed=0)
