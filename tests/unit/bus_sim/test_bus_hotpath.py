"""The round trip's fast path keeps the log complete: every message counted and logged once,
with its log time taken before it left, even when logging happens after the send."""

from __future__ import annotations

import time

import pytest

from bus_sim.bus import Bus, IncomingQuery
from protocol import envelope, keys
from protocol import messages as m
from protocol.envelope import ProtocolError, decode, encode
from recordings.ledger import Ledger
from recordings.mcap_io import read_messages


class LoopBus(Bus):
    """Queries go straight to a peer's _handle; records when each reply was handed over."""

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self.peer: LoopBus | None = None
        self.sent_at: list[int] = []
        self.fail_respond = False

    def _get(self, key, payload, timeout):
        out: list[bytes] = []

        def respond(data: bytes) -> None:
            self.peer.sent_at.append(time.time_ns())
            if self.peer.fail_respond:
                raise ConnectionError("peer gone")
            out.append(data)

        self.peer._handle(IncomingQuery(key, key.rsplit("/", 1)[-1], payload, respond,
                                        lambda: None))
        return out

    def _declare_queryable(self, key, endpoint):
        pass

    def declare_alive(self):
        pass

    def watch_alive(self, on_change):
        pass

    def close(self):
        self.ledger.close()


@pytest.fixture
def pair(tmp_path):
    a = LoopBus("r", "student0", Ledger("student0", "r", tmp_path))
    b = LoopBus("r", "teacher1", Ledger("teacher1", "r", tmp_path))
    a.peer, b.peer = b, a
    b.serve(keys.CLASSES, lambda env, body: m.ClassesReply(classes=[1], num_classes=4),
            {m.CLASSES_QUERY})
    return a, b


def test_every_message_counted_and_logged_once_with_log_time_before_send(pair, tmp_path):
    a, b = pair
    for _ in range(50):
        a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=1)
    a.close()
    b.close()
    sa, sb = a.ledger.summary(), b.ledger.summary()
    assert sa["sent"] == sb["received"] and sb["sent"] == sa["received"]
    assert sa["sent"]["messages"] == sb["sent"]["messages"] == 50
    replies, _, complete = read_messages(tmp_path / "teacher1.mcap")
    assert complete and len(replies) == 50
    assert sum(len(r.data) for r in replies) == sb["sent"]["bytes"]
    # Logged after the reply left, but stamped before it: log_time <= hand-over time.
    assert all(r.log_time <= t for r, t in zip(replies, b.sent_at, strict=True))
    assert [decode(r.data)[0].seq for r in replies] == list(range(50))
    requests, _, _ = read_messages(tmp_path / "student0.mcap")
    assert [decode(r.data)[0].seq for r in requests] == list(range(50))


def test_a_reply_that_fails_to_leave_is_still_counted_and_logged(pair, tmp_path):
    a, b = pair
    b.fail_respond = True
    with pytest.raises(ConnectionError):
        a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=1)
    assert b.ledger.sent["messages"] == 1  # as before the reordering: counted either way
    assert a.ledger.sent["messages"] == 1
    b.close()
    assert len(read_messages(tmp_path / "teacher1.mcap")[0]) == 1


def test_logged_bytes_are_the_envelope_encoding_of_the_message(pair, tmp_path):
    a, b = pair
    a.stage = 3
    a.request("teacher1", keys.CLASSES, m.ClassesQuery(), timeout=1)
    a.close()
    (rec,), _, _ = read_messages(tmp_path / "student0.mcap")
    env, body = decode(rec.data)
    assert (env.kind, env.src, env.dst, env.seq, env.stage) == (
        "classes.query", "student0", "teacher1", 0, 3)
    assert rec.publish_time == env.t and rec.sequence == env.seq
    assert rec.data == encode(body, run="r", src="student0", dst="teacher1", seq=0, stage=3,
                              t=env.t)


def test_id_cache_keeps_refusing_invalid_ids_and_stays_bounded(monkeypatch):
    monkeypatch.setattr(envelope, "_valid_ids", set())
    monkeypatch.setattr(envelope, "_MAX_CACHED_IDS", 10)
    for i in range(30):
        env, _ = decode(encode(m.Ack(), run="r", src=f"robot{i}", dst="x", seq=0, stage=0, t=0))
        assert env.src == f"robot{i}"
    assert len(envelope._valid_ids) == 10
    import msgspec

    bad = msgspec.msgpack.encode([1, "ack", "r", "a/b", "x", 0, 0, 0, {}])
    for _ in range(2):  # refused every time, never cached
        with pytest.raises(ProtocolError) as ei:
            decode(bad)
        assert ei.value.code == "malformed"
    assert "a/b" not in envelope._valid_ids


def test_one_pass_encoding_is_byte_identical_to_the_embedded_body_encoding():
    import msgspec
    import numpy as np

    from protocol import PROTOCOL_VERSION, ccl, pseudo
    from protocol.envelope import Envelope

    enc = msgspec.msgpack.Encoder()
    q = pseudo.encode_queries(np.eye(3, 8, dtype=np.float32), num_classes=8, x_enc="f16")
    bodies = [m.Ack(), m.ClassesQuery(), m.ClassesReply(classes=[1, 5], num_classes=9),
              m.Error(code="internal", detail="x" * 300),
              ccl.CpmQuery(queries=q, p_enc="f32", p_k=3)]
    for body in bodies:
        for seq, t in ((0, 0), (127, 1), (128, 2**63 - 1), (70_000, 1_734_000_000_000_000_000)):
            kind = type(body).__name__
            old = enc.encode(Envelope(PROTOCOL_VERSION, m.KIND_OF[type(body)], "run-1", "a",
                                      "b_2", seq, 7, t, msgspec.Raw(enc.encode(body))))
            new = encode(body, run="run-1", src="a", dst="b_2", seq=seq, stage=7, t=t)
            assert new == old, kind


def _outcome(f, *a, **k):
    try:
        env, body = f(*a, **k)
    except ProtocolError as e:
        return ("refused", e.code, e.detail)
    return ("ok", tuple(getattr(env, n) for n in envelope.Envelope.__struct_fields__[:-1]),
            body)


def test_decode_as_gives_what_decode_gives_for_every_message(monkeypatch):
    """The one-pass decode is only a shortcut: same result, same refusal, whatever the guess."""
    import msgspec

    monkeypatch.setattr(envelope, "_valid_ids", set())
    ok = encode(m.ClassesReply(classes=[1, 5], num_classes=9), run="r", src="teacher1",
                dst="student0", seq=4, stage=2, t=9)
    raw = msgspec.msgpack.decode(ok)
    variants = {
        "valid": ok,
        "other kind": encode(m.Ack(), run="r", src="teacher1", dst="student0", seq=5,
                             stage=2, t=9),
        "error reply": encode(m.Error(code="internal", detail="x"), run="r", src="teacher1",
                              dst="student0", seq=6, stage=2, t=9),
        "wrong run": msgspec.msgpack.encode([*raw[:2], "q", *raw[3:]]),
        "wrong receiver": msgspec.msgpack.encode([*raw[:4], "student9", *raw[5:]]),
        "bad sender id": msgspec.msgpack.encode([*raw[:3], "a/b", *raw[4:]]),
        "bad version": msgspec.msgpack.encode([99, *raw[1:]]),
        "bad body": msgspec.msgpack.encode([*raw[:8], {"classes": [1], "num_classes": "9"}]),
        "kind of another body": msgspec.msgpack.encode([raw[0], "ack", *raw[2:]]),
        "truncated": ok[:-2],
    }
    for accept in (None, frozenset({"classes.reply"}), frozenset({"ack"})):
        for guess in (None, m.ClassesReply, m.Ack):
            for name, payload in variants.items():
                for _ in range(2):  # before and after the ids are cached
                    want = _outcome(decode, payload, run="r", dst="student0", accept=accept)
                    got = _outcome(envelope.decode_as, payload, guess, run="r",
                                   dst="student0", accept=accept)
                    assert got == want, (name, guess, accept)
    assert _outcome(envelope.decode_as, ok, m.ClassesReply, run="r", dst="student0",
                    max_bytes=len(ok) - 1)[1] == "too_large"
