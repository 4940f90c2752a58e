"""The round-trip benchmark's interleaving: a sample counts only after a query of its own side."""

from __future__ import annotations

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


def test_tail_report_splits_trips_by_the_writes_they_overlap() -> None:
    # Counted trips are every other one (after the same side), as interleave counts them.
    trips = [("raw", 0.0, 1.0), ("agent", 1.0, 2.0), ("agent", 2.0, 3.0), ("raw", 3.0, 4.0),
             ("raw", 4.0, 5.0), ("agent", 5.0, 6.0), ("agent", 6.0, 8.0), ("raw", 8.0, 9.0)]
    res = {"raw": [1.0, 1.0], "agent": [1.0, 2.0], "trips": trips,
           "client_writes": [(6.5, 6.6)], "server_writes": [(2.2, 2.3), (6.7, 6.8)]}
    lines = "\n".join(tail_report(res))
    assert "client 1, server 2" in lines
    assert "no write" not in lines  # the counted trips are 2-3 and 6-8: both carry a write
    assert "server's only :     1" in lines  # 2-3: the server's write at 2.2
    assert "both          :     1" in lines  # 6-8: both robots' writes
    assert "client's only" not in lines  # the client wrote only inside 6-8
