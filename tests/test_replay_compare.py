"""The replay diff: identical recordings pass, any changed field is named with a short diff."""

from __future__ import annotations

import msgpack

from recordings.mcap_io import Recorded
from recordings.replay import compare

KEY = "fleet/r/teacher1/program"


def rec(src, seq, body, *, kind="program.pseudo", t=0, topic=KEY):
    data = msgpack.packb([1, kind, "r", src, "student0", seq, 1, t, body])
    return Recorded(topic, t, t, seq, data)


BASE = [rec("teacher1", 0, {"khot": {"n": 2, "x": b"\x01\x02\x03"}, "queries": 5}),
        rec("teacher1", 1, {"khot": None, "queries": 1})]


def test_identical_up_to_send_time():
    again = [rec("teacher1", 0, {"khot": {"n": 2, "x": b"\x01\x02\x03"}, "queries": 5}, t=99),
             rec("teacher1", 1, {"khot": None, "queries": 1}, t=100)]
    assert compare(BASE, again) is None


def test_changed_bytes_are_located():
    changed = [rec("teacher1", 0, {"khot": {"n": 2, "x": b"\x01\x09\x03"}, "queries": 5}),
               BASE[1]]
    d = compare(BASE, changed)
    assert d is not None and (d.key, d.src, d.seq) == (KEY, "teacher1", 0)
    assert d.field == "body.khot.x (byte 1)"
    assert "02" in d.recorded and "09" in d.replayed
    assert "first divergence" in str(d)


def test_changed_number_missing_and_extra_messages():
    d = compare(BASE, [rec("teacher1", 0, {"khot": {"n": 3, "x": b"\x01\x02\x03"},
                                            "queries": 5}), BASE[1]])
    assert d.field == "body.khot.n" and d.recorded == "2" and d.replayed == "3"
    d = compare(BASE, BASE[:1])
    assert d.seq == 1 and d.replayed == "<not sent>"
    d = compare(BASE[:1], BASE)
    assert d.seq == 1 and d.recorded == "<not recorded>"
    d = compare(BASE, [rec("teacher1", 0, BASE and {"khot": {"n": 2, "x": b"\x01\x02\x03"},
                                                    "queries": 5}, kind="error"), BASE[1]])
    assert d.field == "kind"
