"""The DSI fleet's data and its reference: each session's cut, the ridge teacher, W's digest,
accuracy of argmax(x W), and the centralised W over all the same data pooled (Appendix A).

The nodes build their sessions with these functions, and the supervisor rebuilds the pooled
batch with the same ones, so "the fleet's W equals the centralised W" compares like with like.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.dsi_config import DsiConfig
from bus_sim.world import World

from .labels import entropy_filter, softmax
from .splits import cut_session
from .statistics import Statistics


@dataclass(frozen=True)
class SessionData:
    """One session's train and test frames (descriptors float32, labels int64)."""

    X_train: np.ndarray
    y_train: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray


def session_data(world: World, index: int, date: str, dsi_cfg: DsiConfig,
                 seed: int) -> SessionData:
    """Session `index` cut exactly as `experiment.world_tasks` cuts it (splits.cut_session),
    for one S2 Pattern."""
    X = world.descriptors(date, dsi_cfg.backbone)
    y = world.s2_labels(date, dsi_cfg.pattern).astype(np.int64)
    tr, te = cut_session(X.shape[0], index, seed=seed,
                         train_per_session=dsi_cfg.train_per_session,
                         test_per_session=dsi_cfg.test_per_session)
    return SessionData(X[tr].copy(), y[tr], X[te].copy(), y[te])


class RidgeTeacher:
    """The black-box teacher of the `labels = "teacher"` mode: a ridge classifier fit on one
    training session; it answers P(y|x) = softmax(x W_t / T) and nothing else."""

    def __init__(self, world: World, dsi_cfg: DsiConfig, seed: int) -> None:
        date = world.training_dates[dsi_cfg.teacher_session]
        d = session_data(world, dsi_cfg.teacher_session, date, dsi_cfg, seed)
        s = Statistics(d.X_train.shape[1], world.s2_num_classes(dsi_cfg.pattern))
        s.update(d.X_train, d.y_train)
        self._W = s.solve(dsi_cfg.lam)
        self.temperature = dsi_cfg.temperature

    def probs(self, X: np.ndarray) -> np.ndarray:
        return softmax(X.astype(np.float64) @ self._W, self.temperature)


def w_bytes(W: np.ndarray) -> bytes:
    return np.ascontiguousarray(W, dtype="<f8").tobytes()


def w_digest(W: np.ndarray) -> str:
    return hashlib.blake2b(w_bytes(W), digest_size=16).hexdigest()


def evaluate(W: np.ndarray, tests: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """Top-1 accuracy of argmax(x W) and per-class counts over the given test sets."""
    if not tests:
        return {"test_samples": 0, "correct": 0, "accuracy": 0.0, "class_correct": {},
                "class_total": {}}
    X = np.concatenate([t[0] for t in tests]).astype(np.float64)
    y = np.concatenate([t[1] for t in tests])
    pred = np.argmax(X @ W, axis=1)
    hit = pred == y
    classes = np.unique(y)
    return {"test_samples": int(y.size), "correct": int(hit.sum()),
            "accuracy": float(hit.mean()),
            "class_correct": {int(c): int(hit[y == c].sum()) for c in classes},
            "class_total": {int(c): int((y == c).sum()) for c in classes}}


def centralised(world: World, d: DsiConfig, seed: int,
                sessions: list[int]) -> tuple[Statistics, list[tuple[Any, Any]]]:
    """One Statistics over every session's training frames pooled (the batch of App. A),
    and every session's test frames; built in-process from the same seed."""
    teacher = RidgeTeacher(world, d, seed) if d.labels == "teacher" else None
    dates = world.training_dates
    data = [session_data(world, i, dates[i], d, seed) for i in sessions]
    X = np.concatenate([s.X_train for s in data])
    y = np.concatenate([s.y_train for s in data])
    pooled = Statistics(X.shape[1], world.s2_num_classes(d.pattern), keep_raw=False)
    if teacher is None:
        pooled.update(X, y)
    else:
        P = teacher.probs(X)
        keep = np.ones(len(P), bool) if d.tau is None else entropy_filter(P, d.tau)
        pooled.update(X[keep], P[keep])
    return pooled, [(s.X_test, s.y_test) for s in data]


def rel_diff(A: np.ndarray, B: np.ndarray) -> float:
    """max |A - B| / max |B| (0 when both are 0)."""
    scale = float(np.max(np.abs(B))) if B.size else 0.0
    diff = float(np.max(np.abs(A - B))) if A.size else 0.0
    return diff / scale if scale > 0 else diff
