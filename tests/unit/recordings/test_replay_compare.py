"""The replay judge: identical, equivalent (floats within tolerance), diverged (field named)."""

from __future__ import annotations

import msgpack
import numpy as np

from protocol.tolerance import ACCURACY_ATOL, RTOL
from recordings.mcap_io import Recorded
from recordings.replay import DIVERGED, EQUIVALENT, IDENTICAL, compare

KEY = "fleet/r/teacher1/program"


def rec(src, seq, body, *, kind="program.pseudo", t=0, topic=KEY):
    data = msgpack.packb([1, kind, "r", src, "student0", seq, 1, t, body])
    return Recorded(topic, t, t, seq, data)


def pseudo(p: np.ndarray, x: bytes = b"\x01\x02\x03", n: int = 2) -> dict:
    """A program.pseudo body whose k-hot block carries float16 probabilities `p`."""
    block = {"n": n, "C": 4, "k": 2, "x_enc": "khot", "p_enc": "f16", "p_k": 10, "x": x,
             "p": np.asarray(p, "<f2").tobytes()}
    return {"classes": [0, 1], "pseudo": {"C": 4, "khot": block}, "queries": 5}


P = np.array([[0.5, 0.25, 0.125, 0.125], [0.7, 0.1, 0.1, 0.1]])
BASE = [rec("teacher1", 0, pseudo(P)), rec("teacher1", 1, {"queries": 1}, kind="ack")]


def one_ulp_up(p: np.ndarray, i: int) -> np.ndarray:
    f = np.asarray(p, "<f2").ravel().copy()
    f[i] = np.nextafter(f[i], np.float16(1))
    return f.reshape(p.shape)


def test_identical_up_to_send_time():
    again = [rec("teacher1", 0, pseudo(P), t=99), rec("teacher1", 1, {"queries": 1}, kind="ack",
                                                       t=100)]
    v = compare(BASE, again)
    assert v.verdict == IDENTICAL and v.divergence is None and v.messages == 2
    assert compare(BASE, again, exact=True).verdict == IDENTICAL


def test_one_float16_ulp_is_equivalent_and_reported():
    noisy = [rec("teacher1", 0, pseudo(one_ulp_up(P, 4))), BASE[1]]
    v = compare(BASE, noisy)
    assert v.verdict == EQUIVALENT, v.summary()
    (dev,) = v.deviations
    assert dev.field == "body.pseudo.khot.p" and dev.where == "teacher1#0"
    assert 0 < dev.largest <= RTOL["<f2"]
    ex = compare(BASE, noisy, exact=True)
    assert ex.verdict == DIVERGED and ex.divergence.reason == "numeric, within tolerance"
    assert ex.divergence.field.startswith("body.pseudo.khot.p (byte ")


def test_a_real_float_change_is_numeric_divergence_with_field_and_values():
    changed = P.copy()
    changed[1] = [0.4, 0.3, 0.2, 0.1]
    v = compare(BASE, [rec("teacher1", 0, pseudo(changed)), BASE[1]])
    assert v.verdict == DIVERGED
    d = v.divergence
    assert (d.key, d.src, d.seq, d.reason) == (KEY, "teacher1", 0, "numeric")
    assert d.field == "body.pseudo.khot.p (value 4)"
    assert "0.7" in d.recorded and "0.4" in d.replayed and "tolerance" in d.replayed


def test_discrete_bytes_are_exact_even_beside_floats():
    # k-hot indices are packed class ids: one changed bit is a structural divergence.
    v = compare(BASE, [rec("teacher1", 0, pseudo(P, x=b"\x01\x09\x03")), BASE[1]])
    assert v.verdict == DIVERGED and v.divergence.reason == "structural"
    assert v.divergence.field == "body.pseudo.khot.x (byte 1)"
    assert "02" in v.divergence.recorded and "09" in v.divergence.replayed


def test_changed_number_missing_and_extra_messages_and_kind():
    v = compare(BASE, [rec("teacher1", 0, pseudo(P, n=3)), BASE[1]])
    assert v.divergence.field == "body.pseudo.khot.n"
    assert (v.divergence.recorded, v.divergence.replayed) == ("2", "3")
    v = compare(BASE, BASE[:1])
    assert v.divergence.seq == 1 and v.divergence.replayed == "<not sent>"
    v = compare(BASE[:1], BASE)
    assert v.divergence.seq == 1 and v.divergence.recorded == "<not recorded>"
    v = compare(BASE, [rec("teacher1", 0, pseudo(P), kind="error"), BASE[1]])
    assert v.divergence.field == "kind"


def report(acc: float) -> Recorded:
    body = {"stage": 1, "teacher": "teacher1", "accuracy": acc, "macro_accuracy": 0.2,
            "pseudo_samples": 20, "known_classes": [1, 2]}
    return rec("student0", 0, body, kind="control.stage_report", topic="fleet/r/student0/control")


def test_accuracy_scalars_have_an_absolute_tolerance():
    assert compare([report(0.5)], [report(0.5 + ACCURACY_ATOL / 2)]).verdict == EQUIVALENT
    v = compare([report(0.5)], [report(0.5 + 2 * ACCURACY_ATOL)])
    assert v.verdict == DIVERGED and v.divergence.field == "body.accuracy"


def evals(*digests: str) -> list[Recorded]:
    return [rec(f"dsi{i}", 0, {"accuracy": 0.5, "w_digest": d}, kind="control.dsi_eval_report",
                topic=f"fleet/r/dsi{i}/control") for i, d in enumerate(digests)]


def test_digests_compare_by_the_partition_they_induce():
    # Every robot held the same W; on another CPU W's last bits differ, but all still agree.
    assert compare(evals("aa", "aa", "aa"), evals("bb", "bb", "bb")).verdict == EQUIVALENT
    v = compare(evals("aa", "aa", "aa"), evals("bb", "bb", "cc"))
    assert v.verdict == DIVERGED and v.divergence.field == "body.w_digest"
    assert compare(evals("aa", "dd"), evals("bb", "bb")).verdict == DIVERGED
