"""The facts docs/protocol.md states for a third party's implementation hold in the code."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from agents.learning.ccl.base import PseudoSet
from agents.learning.ccl.wire import WireEncoding, pseudo_to_wire
from protocol.ccl import ProgramQuery, ProgramRequest, check_encodings
from protocol.envelope import ProtocolError, decode, encode
from protocol.pseudo import (
    CpmBlock,
    QueryBlock,
    decode_cpms,
    decode_queries,
    encode_cpms,
    index_bits,
    pack_indices,
)
from protocol.status import MAX_SESSIONS, StatusReply
from recordings.ledger import Ledger
from tests.helpers.paths import ROOT

DOC = " ".join((ROOT / "docs" / "protocol.md").read_text().split())  # line breaks as spaces


def test_b_is_ceil_log2_c_at_least_one_and_c_below_2_is_refused():
    assert all(index_bits(C) == (C - 1).bit_length() for C in range(2, 4097))
    assert [index_bits(C) for C in (2, 3, 4, 100, 4096)] == [1, 2, 2, 7, 12]
    assert (1 - 1).bit_length() == 0  # what a client's formula gives at C = 1 ...
    with pytest.raises(ValueError, match=r"num_classes must be an int in \[2, 4096\], got 1"):
        index_bits(1)  # ... which never occurs: a block with C < 2 is refused
    with pytest.raises(ValueError, match=r"in \[2, 4096\], got 1"):
        decode_queries(QueryBlock(n=0, C=1, k=1, x_enc="khot", x=b""))
    assert "C = 2 → 1 bit, 3–4 → 2, 100 → 7, 4096 → 12" in DOC


def test_topk_is_all_rows_indices_then_all_rows_float16_values_in_rank_order():
    # The docs' example, byte for byte.
    one = encode_cpms(np.array([[0.1, 0.6, 0.05, 0.2, 0.05]]), num_classes=5, p_enc="topk",
                      p_k=2)
    assert one.p == bytes.fromhex("2ccd386632") and "`p` = `2c cd 38 66 32`" in DOC
    # Several rows: first every row's packed indices (largest P first, ties to the smaller
    # id), then every row's values, row by row, as little-endian float16.
    P = np.array([[0.1, 0.2, 0.3, 0.4, 0.0, 0.0, 0.0],
                  [0.25, 0.25, 0.0, 0.0, 0.5, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    block = encode_cpms(P, num_classes=7, p_enc="topk", p_k=3)
    top = np.array([[3, 2, 1], [4, 0, 1], [6, 0, 1]])
    vals = np.take_along_axis(P, top, axis=1)
    assert block.p == pack_indices(top, 7) + vals.astype("<f2").tobytes()
    assert len(pack_indices(top, 7)) == 3 * ((3 * 3 + 7) // 8)  # ceil(p_k*b/8) B per row
    # A receiver takes the indices in any order: reversed, the same CPMs come back.
    shuffled = pack_indices(top[:, ::-1], 7) + vals[:, ::-1].astype("<f2").tobytes()
    got = decode_cpms(CpmBlock(n=3, C=7, p_enc="topk", p_k=3, p=shuffled))
    assert np.allclose(got, decode_cpms(block))


def test_x_dense_is_the_encoding_of_the_dense_rows_only():
    for ok in ("f16", "f32"):
        check_encodings(ok, "f16", 10)
    with pytest.raises(ValueError, match="x_dense must be f16 or f32"):
        check_encodings("khot", "f16", 10)
    wire = pseudo_to_wire(PseudoSet.empty(12), WireEncoding(x_dense="f32", p="topk", p_k=3),
                          np.arange(12))
    assert (wire.dense.x_enc, wire.dense.k, wire.khot.x_enc) == ("f32", 0, "khot")
    assert {wire.dense.p_enc, wire.khot.p_enc, wire.dense.p_k, wire.khot.p_k} == {"topk", 3}


def _program_query(request: dict) -> bytes:
    return msgpack.packb([1, "program.query", "r", "me", "teacher1", 0, 1, 0,
                          {"request": request, "x_dense": "f16", "p_enc": "f16", "p_k": 10}])


def test_program_request_sends_every_field_but_reads_omitted_ones_as_defaults():
    sent = msgpack.unpackb(encode(ProgramQuery(request=ProgramRequest(strategy="rr", n=3),
                                               x_dense="f16", p_enc="f16", p_k=10),
                                  run="r", src="a", dst="b", seq=0, stage=0, t=0))[8]
    assert list(sent["request"]) == ["strategy", "n", "k", "oversample", "seed", "r", "base",
                                     "max_rounds", "student_classes", "mix"]
    _, got = decode(_program_query({"n": 3, "strategy": "rr"}), run="r", dst="teacher1")
    assert isinstance(got, ProgramQuery)
    assert got.request == ProgramRequest(strategy="rr", n=3, k=10, oversample=4, seed=0, r=1,
                                         base="rr", max_rounds=8, student_classes=(), mix=0.5)
    with pytest.raises(ProtocolError) as e:
        decode(_program_query({"strategy": "rr"}), run="r", dst="teacher1")
    assert e.value.code == "invalid_body"
    assert f"``{e.value.detail} ``" in DOC  # the docs quote the refusal exactly


def _status(session: str) -> bytes:
    body = StatusReply(robot="dsi0", run="r", role="dsi", index=1, session=session,
                       scenario=0, seed=0, plan="0" * 32, service=False, host="h", pid=1,
                       log_dir="/", endpoints=[], strategies=[])
    return encode(body, run="r", src="dsi0", dst="me", seq=0, stage=0, t=0)


def test_status_session_is_one_date_or_a_dsi_nodes_dates_comma_joined():
    dates = [f"2012-{m:02d}-{d:02d}" for m in range(1, 9) for d in range(1, 9)]
    assert len(dates) == MAX_SESSIONS == 64
    for ok in ("", "2012-01-08", ",".join(dates[:9]), ",".join(dates)):
        assert decode(_status(ok), run="r", dst="me")[1].session == ok
    for bad in (",".join([*dates, "2013-01-01"]), "2012-01-08,,2012-01-15", ",2012-01-08",
                "x" * 65):
        with pytest.raises(ProtocolError, match="session"):
            decode(_status(bad), run="r", dst="me")
    assert "at most 64 dates of 1–64 characters without a comma" in DOC


def test_the_ledgers_outside_section_has_the_documented_shape():
    outside = Ledger("teacher1", "r", None).summary()["outside"]
    assert outside == {"received": {"messages": 0, "bytes": 0},
                       "sent": {"messages": 0, "bytes": 0}}
    assert ('`{"received": {"messages": int, "bytes": int}, "sent": {"messages": int, '
            '"bytes": int}}`') in DOC
