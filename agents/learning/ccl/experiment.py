"""In-process CCL experiment engine: the paper's protocol of Sec. V-A, one condition at a time.

Sessions 0..24 by date; in scenario j (0..5) model i (0 = student, 1..3 = teachers) is trained
on session (6i + j) mod 25 with K = 10 random classes of that session; the student meets the
teachers in order and is evaluated (top-1, macro) on the test session after every stage.

Every random choice is a function of (seed, scenario, stage-or-model, role) only, never of the
strategy, N or the order conditions run in: a subset of a sweep reproduces its numbers exactly,
and all strategies see the same teachers and the same stage-0 student (common random numbers).
`build_teacher` / `build_student` are the per-process halves the fleet can call separately.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from agents.learning.mlp import evaluate_retention, train_supervised

from .base import TeacherState
from .config import SEED_ROLES, ExperimentConfig, derive_seed, model_inputs, session_index
from .encounter import EncounterSpec, LocalTeacher, meet
from .pipeline import StudentState
from .registry import PRIOR_FAMILY, REPLAY_FAMILY, get_strategy
from .wire import WireEncoding

__all__ = ["SEED_ROLES", "ExperimentConfig", "build_student", "build_teacher", "derive_seed",
           "model_data", "model_inputs", "run_condition", "session_index"]

# Training sets are retained (Sec. V-A (1)) for the oracles: Replay, Prior and Mixup (variants).
BUFFER_STRATEGIES = REPLAY_FAMILY + PRIOR_FAMILY


class _ByDate(Sequence):
    """Sessions of a date-keyed mapping as a sequence in date order, read lazily."""

    def __init__(self, m: Mapping[Any, tuple]) -> None:
        self._m, self._keys = m, sorted(m)

    def __len__(self) -> int:
        return len(self._keys)

    def __getitem__(self, i):  # type: ignore[override]
        return self._m[self._keys[i]]


def _sessions(features_by_date: Mapping[Any, tuple] | Sequence[tuple]) -> Sequence[tuple]:
    """Session id -> (X, y); only the sessions a condition uses are ever read (lazy inputs OK)."""
    if isinstance(features_by_date, Mapping):
        return _ByDate(features_by_date)  # ids in date order (Sec. V-A (2))
    return features_by_date


def model_data(
    features_by_date: Mapping[Any, tuple] | Sequence[tuple],
    model_id: int, scenario: int, *, seed: int, cfg: ExperimentConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(classes, X, y) model `model_id` experiences: K random classes of its session, all their
    samples of that session, as model inputs."""
    sessions = _sessions(features_by_date)
    X, y = sessions[session_index(model_id, scenario, len(sessions))]
    y = np.asarray(y, np.int64)
    present = np.unique(y)
    rng = np.random.default_rng(derive_seed(seed, scenario, model_id, "classes"))
    k = min(cfg.k_classes, present.size)
    classes = np.sort(rng.choice(present, size=k, replace=False))
    m = np.isin(y, classes)
    return classes, model_inputs(X[m], cfg), y[m]


def _trained(features_by_date, model_id, scenario, num_classes, seed, cfg, cache):
    key = (seed, scenario, model_id, num_classes, cfg.k_classes, cfg.input_repr, cfg.rr_k,
           cfg.train)
    if cache is not None and key in cache:
        return cache[key]
    classes, X, y = model_data(features_by_date, model_id, scenario, seed=seed, cfg=cfg)
    model = train_supervised(X, y, num_classes, seed=derive_seed(seed, scenario, model_id, "train"),
                             config=cfg.train)
    out = (model, classes, X, y)
    if cache is not None:
        cache[key] = out
    return out


def build_teacher(features_by_date, teacher_id: int, scenario: int, num_classes: int, *,
                  seed: int, strategy: str, cfg: ExperimentConfig | None = None,
                  cache: dict | None = None) -> TeacherState:
    """Teacher-side half: teacher i (1..3) of scenario j, with a replay buffer only for oracles."""
    cfg = cfg or ExperimentConfig()
    if not 1 <= teacher_id <= 3:
        raise ValueError(f"teacher_id must be 1..3, got {teacher_id}")
    model, classes, X, y = _trained(features_by_date, teacher_id, scenario, num_classes, seed,
                                    cfg, cache)
    keep = strategy in REPLAY_FAMILY
    return TeacherState(model, classes, num_classes, X if keep else None, y if keep else None)


def build_student(features_by_date, scenario: int, num_classes: int, *, seed: int,
                  strategy: str, cfg: ExperimentConfig | None = None,
                  cache: dict | None = None) -> StudentState:
    """Student-side half: the stage-0 student (supervised), keeping its samples if allowed."""
    cfg = cfg or ExperimentConfig()
    model, classes, X, y = _trained(features_by_date, 0, scenario, num_classes, seed, cfg, cache)
    keep = strategy in BUFFER_STRATEGIES
    return StudentState(model, classes, num_classes, X if keep else None, y if keep else None)


def _stage0_accuracy(student: StudentState, Xt: np.ndarray, yt: np.ndarray,
                     cache: dict | None) -> tuple[float, float, float]:
    """The stage-0 student is shared by every condition (cached): evaluate it once per test
    set (keyed by the model object, which the cache keeps alive, and the test set's bytes)."""
    if cache is None:
        return evaluate_retention(student.model, Xt, yt, student.known)
    key = ("stage0-accuracy", id(student.model),
           hashlib.sha256(Xt.tobytes()).hexdigest(), hashlib.sha256(yt.tobytes()).hexdigest())
    if key not in cache:
        cache[key] = evaluate_retention(student.model, Xt, yt, student.known)
    return cache[key]


def run_condition(
    features_by_date: Mapping[Any, tuple] | Sequence[tuple],
    test_XY: tuple[np.ndarray, np.ndarray],
    num_classes: int,
    strategy: str,
    n: int,
    scenario: int,
    *,
    seed: int,
    encoding: WireEncoding | None = None,
    config: ExperimentConfig | None = None,
    cache: dict | None = None,
) -> list[dict[str, Any]]:
    """One (strategy, N, scenario) condition -> one row per stage 0..num_teachers.

    Every teacher reply goes through the wire encoding (encode, validate, decode), so accuracy
    reflects what a student would receive and `bytes` is the exact teacher->student payload.
    `cache` (a dict) shares trained stage-0 models across conditions; it never changes results.
    """
    enc = encoding or WireEncoding()
    cfg = config or ExperimentConfig()
    get_strategy(strategy)
    if not 0 <= scenario <= 5:
        raise ValueError(f"scenario must be in 0..5, got {scenario}")
    Xt = model_inputs(test_XY[0], cfg)
    yt = np.asarray(test_XY[1], np.int64)
    t0 = time.perf_counter()
    student = build_student(features_by_date, scenario, num_classes, seed=seed,
                            strategy=strategy, cfg=cfg, cache=cache)
    acc, macro, kept = _stage0_accuracy(student, Xt, yt, cache)
    original = student.known.copy()
    base = {"strategy": strategy, "n": n, "scenario": scenario, "seed": seed}
    rows = [{**base, "stage": 0, "accuracy": acc, "macro_accuracy": macro, "retention": kept,
             "pseudo_samples": 0,
             "bytes": 0, "query_bytes": 0, "self_samples": 0, "teacher_queries": 0,
             "known_classes": int(student.known.size), "seconds": time.perf_counter() - t0}]
    for stage in range(1, cfg.num_teachers + 1):
        t1 = time.perf_counter()
        teacher = build_teacher(features_by_date, stage, scenario, num_classes, seed=seed,
                                strategy=strategy, cfg=cfg, cache=cache)
        spec = EncounterSpec(strategy, n, enc, seed=seed, scenario=scenario, stage=stage)
        res = meet(student, LocalTeacher(teacher), spec, cfg)
        student = res.student
        acc, macro, kept = evaluate_retention(student.model, Xt, yt, original)
        rows.append({**base, "stage": stage, "accuracy": acc, "macro_accuracy": macro,
                     "retention": kept,
                     "pseudo_samples": res.pseudo_samples, "bytes": res.payload_bytes,
                     "query_bytes": res.query_bytes, "self_samples": res.self_samples,
                     "teacher_queries": res.teacher_queries,
                     "known_classes": int(student.known.size),
                     "seconds": time.perf_counter() - t1})
    return rows
