"""The named strategy readings (mixup-rr / mixup-entropy, prior / prior-rr / prior-entropy) and
the retention metric, in-process on the synthetic CPM generator."""

from __future__ import annotations

import numpy as np
import pytest

from agents.learning.ccl.base import ProgramRequest
from agents.learning.ccl.experiment import run_condition
from agents.learning.ccl.registry import REGISTRY, run_program
from agents.learning.mlp import evaluate_retention, train_supervised
from tests.helpers.ccl_synthetic import CFG, C, synthetic_by_date


@pytest.fixture(scope="module")
def data():
    return synthetic_by_date()


def _teacher(data):
    from agents.learning.ccl.base import TeacherState

    by_date, _ = data
    X, y = next(iter(by_date.values()))
    keep = np.isin(y, [0, 1, 2, 3])
    model = train_supervised(X[keep], y[keep], C, seed=0, config=CFG.train)
    return TeacherState(model, np.array([0, 1, 2, 3]), C, X[keep], y[keep])


def test_named_mixup_bases_are_the_request_base(data) -> None:
    t = _teacher(data)
    for named, base in (("mixup-rr", "rr"), ("mixup-entropy", "entropy")):
        a = run_program(ProgramRequest(named, 6, seed=4, base="rr"), t)
        b = run_program(ProgramRequest("mixup", 6, seed=4, base=base), t)
        assert np.array_equal(a.P, b.P) and np.array_equal(a.labels, b.labels)
        assert np.bincount(a.labels, minlength=C)[:4].tolist() == [6, 6, 6, 6]
    rr = run_program(ProgramRequest("mixup-rr", 6, seed=4), t)
    en = run_program(ProgramRequest("mixup-entropy", 6, seed=4), t)
    assert not np.array_equal(rr.P, en.P)  # the base matters


def test_prior_readings_replace_or_add(data) -> None:
    by_date, test = data
    rows = {s: run_condition(by_date, test, C, s, 3, 0, seed=0, config=CFG)
            for s in ("rr", "entropy", "prior", "prior-rr", "prior-entropy")}
    for stage in (1, 2, 3):
        own = rows["prior"][stage]
        for added, base in (("prior-rr", "rr"), ("prior-entropy", "entropy")):
            r = rows[added][stage]
            gen = rows[base][0 if stage == 0 else stage]
            # The paper's reading: the student's own samples are *additional* queries.
            assert r["query_bytes"] == own["query_bytes"] > 0
            assert r["bytes"] > own["bytes"]
            assert r["pseudo_samples"] == own["pseudo_samples"] + 3 * 4
        assert gen["query_bytes"] == 0
    assert REGISTRY["prior-rr"].student_side and REGISTRY["prior-entropy"].student_side


def test_retention_is_accuracy_on_the_stage0_classes(data) -> None:
    by_date, test = data
    Xt, yt = test
    X, y = next(iter(by_date.values()))
    model = train_supervised(X, y, C, seed=1, config=CFG.train)
    top1, _, kept = evaluate_retention(model, Xt, yt, np.array([0, 1]))
    pred = model(__import__("torch").from_numpy(Xt)).argmax(1).numpy()
    mine = np.isin(yt, [0, 1])
    assert kept == pytest.approx(float((pred[mine] == yt[mine]).mean()))
    assert evaluate_retention(model, Xt, yt, np.array([], np.int64))[2] == 0.0
    rows = run_condition(by_date, test, C, "rr", 2, 1, seed=0, config=CFG)
    assert all(0.0 <= r["retention"] <= 1.0 for r in rows)
