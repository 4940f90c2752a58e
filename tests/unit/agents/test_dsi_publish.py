"""DSI over publications, in-process (the real robots on the in-process bus): increments
published in chunks, a lost chunk recovered from the publisher's cache, a late joiner and a
restarted node catching up, W exact everywhere; chunks refused whole, never half-summed."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.analytic import Aggregator, Statistics
from agents.learning.analytic.fleet_data import reference
from agents.learning.analytic.holdback import HoldBack
from protocol import chunks, dsi
from protocol import stats as wire
from protocol.envelope import decode, encode
from tests.helpers.dsi_inprocess import WORLDS, fleet

pytestmark = pytest.mark.timeout(300)


def _run(f, units: int) -> None:
    for u in range(units):
        f.unit(u)


def test_star_chunked_increments_with_a_lost_chunk_give_the_centralised_w(tmp_path):
    f = fleet(tmp_path, dim=512, nodes=3, sessions=6, train_per_session=50,
              test_per_session=10)
    lost: list[int] = []
    # The aggregator misses the first chunk of every message: the second reveals the gap.
    f.net.lose = lambda key, robot, n: robot == "aggregator" and key.split("/")[2] != robot \
        and n % 2 == 0 and not lost.append(n)
    f.start("aggregator")
    for n in f.nodes:
        f.start(n)
    _run(f, 6)
    assert all(r.chunks == 2 and r.encoding == "dense" for r in f.reports)  # 1.1 MB each
    assert len(lost) == 6 and f.robots["aggregator"].bus.missed == {}
    assert [r.total_count for r in f.reports] == sorted(r.total_count for r in f.reports)
    Ws = f.evaluate()
    assert f.worst(Ws) <= 1e-12
    assert len({e.w_digest for e in f.evals.values()}) == 1
    assert f.robots["aggregator"].agg.accepted == 6
    f.close()


def test_p2p_late_joiner_and_restarted_node_catch_up_exactly(tmp_path):
    f = fleet(tmp_path, dim=32, nodes=3, sessions=8, train_per_session=60,
              test_per_session=10, topology="p2p", late_join_after=4)
    for n in f.nodes[:2]:
        f.start(n)
    _run(f, 4)
    f.start("dsi2")  # joins after 4 sessions: history brings every increment so far
    # dsi0 misses dsi1's next publications live; the next one (or the cache) brings them.
    f.net.lose = lambda key, robot, n: robot == "dsi0" and key.endswith("dsi1/stats")
    _run_from(f, 4, 6)
    f.kill("dsi1")  # as SIGKILL: its journal stays; its publisher's cache is gone
    f.net.lose = None
    f.start("dsi1")  # rebuilds from the journal, publishes its increments again
    for u in range(6, 8):
        f.unit(u)
    Ws = f.evaluate()
    assert set(Ws) == set(f.nodes) and f.worst(Ws) <= 1e-12
    ref = f.reference()
    assert all(e.count == ref.pooled.count for e in f.evals.values())
    f.close()


def test_star_restarted_node_continues_its_sequence(tmp_path):
    f = fleet(tmp_path, dim=16, nodes=2, sessions=6, train_per_session=40,
              test_per_session=10)
    f.start("aggregator")
    for n in f.nodes:
        f.start(n)
    _run(f, 3)
    f.kill("dsi0")
    f.start("dsi0")
    _run_from(f, 3, 6)
    seqs = [r.seq for r, u in zip(f.reports, range(6), strict=True) if u % 2 == 0]
    assert seqs == [0, 1, 2]  # no seq reused after the restart (the aggregator would refuse)
    assert all(r.accepted for r in f.reports)
    assert f.worst(f.evaluate()) <= 1e-12
    f.close()


def _run_from(f, a: int, b: int) -> None:
    for u in range(a, b):
        f.unit(u)


# ----------------------------------------------------------------------------- chunks


def _dense(dim: int = 64, n: int = 300, seed: int = 0) -> wire.StatsDense:
    rng = np.random.default_rng(seed)
    s = Statistics(dim, 5)
    s.update(rng.standard_normal((n, dim)).astype(np.float32), rng.integers(0, 5, n))
    body = s.to_message(allow_raw=False, seq=3)
    assert isinstance(body, wire.StatsDense)
    return body


def _wire(part):  # through the envelope and back, as a subscriber decodes it
    return decode(encode(part, run="r", src="n", dst="everyone", seq=0, stage=1, t=0))[1]


def test_chunks_reassemble_in_any_order_and_duplicates_change_nothing():
    body = _dense()
    parts = [_wire(p) for p in chunks.split(body, chunk_bytes=2000)]
    assert len(parts) == chunks.chunk_count(body, 2000) > 5
    r = chunks.Reassembler(64, 5)
    rng = np.random.default_rng(1)
    order = list(rng.permutation(len(parts))) + [0, len(parts) - 1]
    done = [r.add("n", parts[i]) for i in order]
    bodies = [d.body for d in done if d.body is not None]
    assert bodies == [body] and done[-1].duplicate == body.seq and r.pending() == []


@pytest.mark.parametrize("fault", ["crc", "header", "overlap", "digest", "shape"])
def test_a_bad_chunk_refuses_the_message_whole(fault):
    body = _dense()
    parts = [_wire(p) for p in chunks.split(body, chunk_bytes=2000)]
    import msgspec

    bad = parts[1]
    if fault == "crc":
        bad = msgspec.structs.replace(bad, data=bad.data[:-8] + b"\0" * 8)
    elif fault == "header":
        bad = msgspec.structs.replace(bad, count=bad.count + 1)
    elif fault == "overlap":
        bad = msgspec.structs.replace(bad, offset=bad.offset - 8)
    elif fault == "digest":  # consistent everywhere, but not the message's
        parts = [msgspec.structs.replace(p, digest="0" * 32) for p in parts]
        bad = parts[1]
    elif fault == "shape":
        bad = msgspec.structs.replace(bad, dim=65)
    r = chunks.Reassembler(64, 5)
    agg = Aggregator(64, 5)
    out = []
    with pytest.raises(wire.StatsValidationError):
        for p in [parts[0], bad, *parts[2:]]:
            got = r.add("n", p).body
            if got is not None:
                out.append(got)
                agg.add("n", got.seq, got)
    assert out == [] and agg.count == 0  # never half-summed


def test_an_incomplete_message_is_evicted_by_newer_ones():
    r = chunks.Reassembler(64, 5, max_partial=1)
    a = [_wire(p) for p in chunks.split(_dense(seed=1), chunk_bytes=2000)]
    b = _dense(seed=2)
    b = [_wire(p) for p in chunks.split(wire.StatsDense(**{**{f: getattr(b, f) for f in
                                                            b.__struct_fields__}, "seq": 4}),
                                        chunk_bytes=2000)]
    for p in a[:-1]:
        r.add("n", p)
    done = [r.add("n", p).body for p in b]
    assert done[-1] is not None and done[-1].seq == 4
    assert r.dropped == [("n", 3, "evicted by a newer message, incomplete")]


def test_raw_messages_chunk_by_rows():
    rng = np.random.default_rng(0)
    s = Statistics(300, 5)
    s.update(rng.standard_normal((40, 300)).astype(np.float32), rng.integers(0, 5, 40))
    body = s.to_message(allow_raw=True, seq=0)
    assert isinstance(body, wire.StatsRaw)
    parts = [_wire(p) for p in chunks.split(body, chunk_bytes=10_000)]
    assert all(isinstance(p, dsi.RawChunk) for p in parts) and len(parts) == 5
    r = chunks.Reassembler(300, 5)
    assert [d.body for d in map(lambda p: r.add("n", p), parts)][-1] == body


# ----------------------------------------------------------------------------- hold-back


def test_holdback_releases_a_class_once_it_has_k_samples():
    h = HoldBack(2, 4)
    X = np.arange(8, dtype=np.float32).reshape(4, 2)
    Xr, yr = h.step(X, np.array([0, 0, 1, 2]))
    assert yr.tolist() == [0, 0] and h.held == 2
    Xr, yr = h.step(X[:1], np.array([1]))
    assert yr.tolist() == [1, 1] and h.held == 1  # the held 1 and the new 1
    soft = HoldBack(2, 4)
    P = np.eye(4)[[3, 3, 1]] * 0.9 + 0.025
    Xr, yr = soft.step(X[:3], P)  # soft targets: the class is the argmax
    assert Xr.shape[0] == 2 and soft.held == 1


def test_packed_aggregation_is_bit_identical_to_full_matrices():
    parts = [_dense(seed=k) for k in range(4)]
    packed, full = Aggregator(64, 5), Aggregator(64, 5)
    for k, b in enumerate(parts):
        packed.add(f"n{k}", 0, b)
        full.add(f"n{k}", 0, Statistics.from_message(b))
    assert np.array_equal(packed.total.R, full.total.R) and packed.count == full.count
    assert packed.total_message() == full.total_message()
    assert np.array_equal(packed.solve(1.0), full.solve(1.0))


def test_reference_replays_each_nodes_holdback(tmp_path):
    f = fleet(tmp_path, dim=16, nodes=2, sessions=4, train_per_session=30,
              test_per_session=10)
    ref = reference(WORLDS[(16,)], f.dsi, 0, list(range(4)))
    assert ref.admitted.count == 4 * 30 > ref.pooled.count == 120 - sum(ref.withheld.values())
