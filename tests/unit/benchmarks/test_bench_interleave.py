"""The round-trip benchmark's interleaving: a sample counts only after a query of its own side."""

from __future__ import annotations

import pytest

from benchmarks.bench_roundtrip import interleave, tail_report


def _run(n: int, block: int) -> tuple[list[str], list[float], list[float]]:
    order: list[str] = []

    def once(side: str):  # the sample is its position in the sequence of all queries
        def f() -> float:
            order.append(side)
            return float(len(order) - 1)
        return f

    raw, agent = interleave(once("raw"), once("agent"), n, block)
    return order, raw, agent


def test_every_counted_query_follows_its_own_side() -> None:
    for block in (1, 2, 50):
        order, raw, agent = _run(120, block)
        assert len(raw) == len(agent) == 120
        for side, samples in (("raw", raw), ("agent", agent)):
            for i in map(int, samples):
                assert order[i] == side and order[i - 1] == side, (block, side, i)


def test_turns_alternate_abba() -> None:
    order, _, _ = _run(4, 1)
    assert order[:8] == ["raw", "agent", "agent", "raw", "raw", "agent", "agent", "raw"]


def test_spans_are_those_of_the_counted_round_trips() -> None:
    spans: dict[str, list[tuple[float, float]]] = {"raw": [], "agent": []}
    calls = [0]

    def once() -> float:  # the sample is the call's number: each span must carry its own
        calls[0] += 1
        return float(calls[0])

    raw, agent = interleave(once, once, 30, 1, spans)
    assert [len(spans[s]) for s in ("raw", "agent")] == [30, 30]
    for side, samples in (("raw", raw), ("agent", agent)):
        assert [t1 - t0 for t0, t1 in spans[side]] == pytest.approx(samples)
        starts = [t0 for t0, _ in spans[side]]
        assert starts == sorted(starts)  # in call order


def test_tail_report_splits_trips_by_the_writes_they_overlap() -> None:
    # Agent round trips 2-3 and 6-8 were counted; the robots' writes overlap them or not.
    res = {"raw": [1.0, 1.0], "agent": [1.0, 2.0],
           "trips": {"raw": [(4.0, 5.0), (8.0, 9.0)], "agent": [(2.0, 3.0), (6.0, 8.0)]},
           "client_writes": [(6.5, 6.6), (9.5, 9.6)], "server_writes": [(2.2, 2.3), (6.7, 6.8)]}
    lines = "\n".join(tail_report(res))
    assert "client 2, server 2" in lines
    assert "no write" not in lines  # both counted agent trips carry a write
    assert "server's only :     1" in lines  # 2-3: the server's write at 2.2
    assert "both          :     1" in lines  # 6-8: both robots' writes
    assert "client's only" not in lines  # the client's other write fell outside every trip
