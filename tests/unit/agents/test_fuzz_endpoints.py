"""Every endpoint of a teacher and a student survives mutated and random messages."""

from __future__ import annotations

import pytest

from agents.fuzzing import build_robot, fuzz

COUNT = 1500  # benchmarks/bench_fuzz.py sends 10,000+ per robot


@pytest.mark.parametrize("role", ["teacher", "student", "aggregator"])
def test_fuzzed_endpoints_answer_typed_errors_and_keep_state(role, tmp_path):
    robot, bus = build_robot(role, str(tmp_path))
    rep = fuzz(robot, bus, COUNT, seed=1)
    assert rep.sent == COUNT
    assert rep.bad_replies == 0
    assert rep.state_changes == 0
    errors = sum(v for k, v in rep.by_reply.items() if k.startswith("error:"))
    assert errors >= COUNT * 0.8, rep.by_reply
    for code in ("malformed", "bad_version", "wrong_run", "unknown_kind", "invalid_body",
                 "too_large"):
        assert rep.by_reply[f"error:{code}"] > 0, (code, rep.by_reply)
    assert bus.ledger.summary()["rejected"]["messages"] > 0


def test_refusal_of_an_envelope_with_bool_fields_is_itself_well_formed(tmp_path):
    """Found by the fuzzer: a bool where the stage belongs must not leak into the reply."""
    import msgpack

    from agents.fuzzing import InboxBus
    from bus_sim.bus import Bus
    from protocol.envelope import decode
    from recordings.ledger import Ledger

    bus: Bus = InboxBus("fuzz", "teacher1", Ledger("teacher1", "fuzz", None))
    bus.serve("classes", lambda env, body: body, {"classes.query"})
    bad = msgpack.packb([1, "classes.query", "fuzz", "x", "teacher1", False, True, 0, {}])
    env, body = decode(bus.deliver("classes", bad))
    assert env.kind == "error" and body.code == "malformed" and env.stage == 0
