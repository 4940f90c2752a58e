"""The privacy audit passes the golden recordings and catches data where it must not be."""

from __future__ import annotations

import time

import msgpack
import msgspec
import numpy as np

from fleet.replay.privacy import audit
from protocol import pseudo
from recordings import privacy
from recordings.golden import GOLDEN
from recordings.mcap_io import McapLog


def test_golden_recordings_pass_the_audit():
    for mcap in sorted(GOLDEN.glob("*.mcap")):
        a = audit(mcap)
        assert a.violations == [], (mcap.name, a.violations)
        assert a.messages > 0


def _write(path, messages):
    log = McapLog(path)
    log.metadata("fleet", {"scenario": 'name = "x"\n', "run_id": "r", "seed": "0"})
    for i, (topic, env) in enumerate(messages):
        log.write(topic, msgpack.packb(env), log_time=i, publish_time=i, seq=i)
    log.close()


def test_dense_rows_in_a_black_box_answer_and_stray_queries_are_violations(tmp_path):
    C = 8
    P = np.full((1, C), 1 / C, np.float32)
    dense = _plain(pseudo.encode_pseudo(np.full((1, C), 0.5, np.float32), P, num_classes=C,
                                        x_enc="f16", p_enc="f16"))
    khot = _plain(pseudo.encode_pseudo(np.zeros((0, 2), np.int64), P[:0], num_classes=C,
                                       x_enc="khot", p_enc="f16"))
    q = _plain(pseudo.encode_queries(np.full((1, C), 0.5, np.float32), num_classes=C,
                                     x_enc="f16"))
    t = time.time_ns()
    msgs = [
        ("fleet/r/teacher1/program", [1, "program.query", "r", "student0", "teacher1", 0, 1, t,
                                      {"request": {"strategy": "rr", "n": 1}, "x_dense": "f16",
                                       "p_enc": "f16", "p_k": 10}]),
        ("fleet/r/teacher1/program", [1, "program.pseudo", "r", "teacher1", "student0", 0, 1, t,
                                      {"classes": [1], "pseudo": {
                                          "C": C, "khot": khot, "dense": dense,
                                          "khot_counts": [0], "dense_counts": [1]},
                                       "shortfall": {}, "queries": 1}]),
        ("fleet/r/teacher1/cpm", [1, "cpm.query", "r", "student0", "teacher1", 1, 1, t,
                                  {"queries": q, "p_enc": "f16", "p_k": 10}]),
    ]
    _write(tmp_path / "bad.mcap", msgs)
    a = privacy.audit(tmp_path / "bad.mcap")  # from the recording alone
    assert any("dense rows in a rr answer" in v for v in a.violations)
    assert any("outside a Prior encounter" in v for v in a.violations)
    assert a.dense_by_teacher[("teacher1", "rr")][0].shape == (1, C)  # kept for the data check


def _plain(block) -> dict:
    return msgspec.to_builtins(block, builtin_types=(bytes,))
