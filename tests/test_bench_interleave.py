"""The round-trip benchmark's interleaving: a sample counts only after a query of its own side."""

from __future__ import annotations

from benchmarks.bench_roundtrip import interleave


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
