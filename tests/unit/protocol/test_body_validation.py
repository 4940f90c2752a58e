"""Every message kind: a missing field or an out-of-range count is `invalid_body`, named in
protocol terms; the envelope refuses negative seq, stage and t (docs/protocol.md)."""

from __future__ import annotations

import msgpack
import msgspec
import numpy as np
import pytest

import protocol  # noqa: F401 - registers every kind
from protocol import ccl, chunks, dsi, pseudo, stats
from protocol import live as lv
from protocol import messages as m
from protocol.envelope import ProtocolError, decode, encode
from protocol.messages import REGISTRY
from protocol.status import StatusQuery, StatusReply, StrategyInfo

META = dict(run="r", src="a", dst="b", seq=0, stage=1, t=1)
_P = np.full((2, 4), 0.25, np.float32)
_KHOT = pseudo.encode_pseudo(np.array([[1, 2], [3, 0]]), _P, num_classes=4, x_enc="khot",
                             p_enc="f16")
_DENSE = pseudo.encode_pseudo(np.zeros((0, 4), np.float32), _P[:0], num_classes=4,
                              x_enc="f16", p_enc="f16")
_RNG = np.random.default_rng(0)
_X = _RNG.random((3, 2))

EXAMPLES: dict[str, m.Body] = {
    m.ERROR: m.Error(code="rejected", detail="no"),
    m.ACK: m.Ack(),
    m.CLASSES_QUERY: m.ClassesQuery(),
    m.CLASSES_REPLY: m.ClassesReply(classes=[1, 2], num_classes=4),
    m.EVALUATE: m.Evaluate(stage=0, strategy="rr"),
    m.ENCOUNTER: m.Encounter(teacher="teacher1", stage=1, strategy="rr", n=2, p_enc="f16",
                             x_dense="f16", p_k=10, link=m.Link(), budget_aware=False,
                             duplicate=False),
    m.STAGE_REPORT: m.stage_report(1, "teacher1", 0.5, 0.4, [1, 2], pseudo_samples=4),
    m.SHUTDOWN: m.Shutdown(reason="done"),
    ccl.PROGRAM_QUERY: ccl.ProgramQuery(request=ccl.ProgramRequest("rr", 2), x_dense="f16",
                                        p_enc="f16", p_k=4),
    ccl.PSEUDO_REPLY: ccl.PseudoReply(classes=[1, 3], pseudo=ccl.PseudoWire(
        C=4, khot=_KHOT, dense=_DENSE, khot_counts=[1, 1], dense_counts=[0, 0]),
        shortfall={3: 1}, queries=5),
    ccl.CPM_QUERY: ccl.CpmQuery(queries=pseudo.encode_queries(np.eye(4, dtype=np.float32),
                                                              num_classes=4, x_enc="f16"),
                                p_enc="f16", p_k=4),
    ccl.CPM_REPLY: ccl.CpmReply(classes=[1], cpms=pseudo.encode_cpms(_P, num_classes=4,
                                                                     p_enc="f16")),
    dsi.STATS_DENSE: stats.encode_dense(_X.T @ _X, _X.T @ _X[:, :1], 3, np.ones(1), seq=1),
    dsi.STATS_RAW: stats.encode_raw(_X.astype(np.float32), np.zeros(3, np.int32), 2, seq=2),
    dsi.STATS_ACK: dsi.StatsAck(seq=1, accepted=True, count=3, messages=1),
    dsi.STATS_DENSE_CHUNK: next(chunks.split(stats.encode_dense(
        _X.T @ _X, _X.T @ _X[:, :1], 3, np.ones(1), seq=1), chunk_bytes=16)),
    dsi.STATS_RAW_CHUNK: next(chunks.split(stats.encode_raw(
        _X.astype(np.float32), np.zeros(3, np.int32), 2, seq=2), chunk_bytes=16)),
    dsi.STATS_RECEIPT: dsi.StatsReceipt(robot="dsi0", seq=1, accepted=True, count=3,
                                        messages=1, error="", detail=""),
    dsi.MODEL_QUERY: dsi.ModelQuery(),
    dsi.MODEL_REPLY: dsi.ModelReply(dim=2, classes=1, count=3, messages=1, lam=0.1,
                                    W=bytes(16)),
    dsi.SESSION: dsi.DsiSession(session=0, date="2012-01-08", shard=0),
    dsi.SESSION_REPORT: dsi.DsiSessionReport(session=0, date="2012-01-08", samples=5,
                                             admitted=4, test_samples=2, seq=0,
                                             encoding="dense", payload_bytes=8,
                                             message_bytes=9, accepted=True, total_count=4,
                                             withheld=1, chunks=1),
    dsi.EVALUATE: dsi.DsiEvaluate(expect={}),
    dsi.EVAL_REPORT: dsi.DsiEvalReport(count=3, messages=1, test_samples=2, correct=1,
                                       accuracy=0.5, class_correct={0: 1},
                                       class_total={0: 2}, w_digest="ab", fetched_bytes=7),
    "status.query": StatusQuery(),
    "status.reply": StatusReply(robot="teacher1", run="r", role="teacher", index=1,
                                session="2012-02-12", scenario=0, seed=0, plan="0" * 32,
                                service=True, host="h", pid=1, log_dir="/x",
                                endpoints=["classes"],
                                strategies=[StrategyInfo(name="rr", version="0.1.0")]),
    lv.TICK: lv.Tick(t=3, t_s=15.0, roster=["r00", "r01"], cells=["new", "-1_2"], last=False),
    lv.POSE: lv.PoseReport(t=3, x=1.0, y=-2.0, heading=0.5, vx=0.1, vy=0.0, classes=[1, 2],
                           hops=[0, 1], num_classes=4),
    lv.STATUS: lv.StatusReport(
        t=3, accuracy=0.5, macro_accuracy=0.4, classes=[1, 2], num_classes=4, kt_bytes=10,
        sent_bytes=20,
        exchanges=[lv.ExchangeRecord(teacher="r01", asked_t=2, arrived_s=11.0, ended_t=3,
                                     outcome="learned", strategy="rr", n_used=10,
                                     p_enc_used="f16", pseudo_samples=20, bytes=10,
                                     messages=2)],
        encounters=[lv.EncounterRecord(peer="r01", start_t=1, end_t=3, start_s=5.0,
                                       end_s=15.0, outcome="out of range")],
        next_cell="0_-3"),
}


def _raw(kind: str, body: dict) -> bytes:
    return msgpack.packb([1, kind, "r", "a", "b", 0, 1, 1, body])


def _body(kind: str) -> dict:
    return msgpack.unpackb(encode(EXAMPLES[kind], **META), strict_map_key=False)[8]


def test_every_kind_has_an_example_that_round_trips():
    assert set(EXAMPLES) == set(REGISTRY)
    for kind, body in EXAMPLES.items():
        assert decode(encode(body, **META))[1] == body, kind


@pytest.mark.parametrize("kind", sorted(REGISTRY))
def test_a_missing_field_is_invalid_body_naming_it(kind):
    for field in _body(kind):
        body = _body(kind)
        del body[field]
        with pytest.raises(ProtocolError) as e:
            decode(_raw(kind, body))
        assert e.value.code == "invalid_body", (kind, field)
        assert f"missing required field `{field}`" in e.value.detail and kind in e.value.detail


@pytest.mark.parametrize("kind", sorted(REGISTRY))
def test_an_extra_field_or_a_negative_count_is_invalid_body(kind):
    with pytest.raises(ProtocolError, match="invalid_body"):
        decode(_raw(kind, {**_body(kind), "extra": 1}))
    counts = [f.name for f in msgspec.structs.fields(REGISTRY[kind])
              if "Meta(ge=0" in repr(f.type) or f.name in ("pid", "index", "scenario")]
    for field in counts:
        with pytest.raises(ProtocolError) as e:
            decode(_raw(kind, {**_body(kind), field: -1}))
        assert e.value.code == "invalid_body" and field in e.value.detail, (kind, field)


def test_out_of_range_values_are_invalid_body_not_rejected():
    cases = [(m.ENCOUNTER, "n", 0, "n (pseudo-samples per class)"),
             (m.ENCOUNTER, "stage", 0, "encounter stage"),
             (m.STAGE_REPORT, "accuracy", 1.5, "accuracy"),
             (m.STAGE_REPORT, "teacher", "no/slash", "invalid teacher"),
             (ccl.PROGRAM_QUERY, "p_enc", "f64", "p_enc"),
             (m.EVALUATE, "stage", 1, "stage-0"),
             ("status.reply", "role", "boss", "role"),
             ("status.reply", "plan", "xyz", "plan"),
             (dsi.SESSION_REPORT, "encoding", "zip", "encoding"),
             (lv.TICK, "cells", ["new"], "one cell (or new) per roster entry"),
             (lv.TICK, "cells", ["new", "1/2"], "cell chunk"),
             (lv.STATUS, "next_cell", "new", "next_cell must be a cell chunk"),
             (lv.STATUS, "next_cell", "3_x", "next_cell must be a cell chunk")]
    for kind, field, value, words in cases:
        with pytest.raises(ProtocolError) as e:
            decode(_raw(kind, {**_body(kind), field: value}))
        assert e.value.code == "invalid_body" and words in e.value.detail, (kind, field, e.value)
    program = _body(ccl.PROGRAM_QUERY)
    program["request"] = {"strategy": "rr", "n": -1}
    with pytest.raises(ProtocolError, match=r"invalid_body: .*field 'n' must be an int"):
        decode(_raw(ccl.PROGRAM_QUERY, program))


@pytest.mark.parametrize("index,name", [(5, "seq"), (6, "stage"), (7, "t")])
def test_negative_envelope_numbers_are_malformed_and_named(index, name):
    env = [1, "control.shutdown", "r", "a", "b", 0, 0, 0, {"reason": ""}]
    env[index] = -1
    with pytest.raises(ProtocolError) as e:
        decode(msgpack.packb(env))
    assert e.value.code == "malformed" and f"`$[{index}]` ({name})" in e.value.detail


def test_dense_blocks_carry_k_zero():
    q = _body(ccl.CPM_QUERY)["queries"]
    assert q["k"] == 0
    _, body = decode(_raw(ccl.CPM_QUERY, {**_body(ccl.CPM_QUERY), "queries": {**q, "k": 2}}))
    with pytest.raises(ValueError, match="k must be 0 for dense x rows"):
        pseudo.decode_queries(body.queries)
