"""The DSI fleet's data and its reference: each session's cut, the ridge teacher, W's digest,
accuracy of argmax(x W), and the centralised W over all the same data pooled (Appendix A).

The nodes build their sessions with these functions, and the supervisor rebuilds the pooled
batch with the same ones, so "the fleet's W equals the centralised W" compares like with like.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.dsi_config import DsiConfig
from bus_sim.world import World

from .acil_reg import RandomBuffer
from .holdback import HoldBack
from .labels import entropy_filter
from .splits import cut_region_session, cut_session, district_frames
from .statistics import Statistics
from .teachers import Labeller, RidgeTeacher, class_labels, labeller, num_classes

__all__ = ["Reference", "RidgeTeacher", "SessionData", "centralised", "evaluate",
           "feature_dim", "min_class_count", "num_classes", "reference", "rel_diff",
           "session_data", "w_bytes", "w_digest"]


@dataclass(frozen=True)
class SessionData:
    """One session's train and test frames (the learner's features float32: the descriptors,
    or their buffer layer ReLU(x B) with [dsi] buffer; labels int64), which frames of session
    `date` the training ones are (a CCL teacher reads their embeddings) and their descriptors
    (a ridge teacher reads those)."""

    X_train: np.ndarray
    y_train: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    date: str = ""
    train_frames: np.ndarray | None = None
    descriptors_train: np.ndarray | None = None


def feature_dim(world: World, d: DsiConfig) -> int:
    """D of the statistics: the descriptors', or the buffer layer's width E."""
    return d.buffer or world.cfg.descriptor_dim


@functools.lru_cache(maxsize=4)
def _buffer(dim: int, width: int, seed: int) -> RandomBuffer:
    return RandomBuffer(dim, width, seed)


@functools.lru_cache(maxsize=4)
def _districts(world: World, sessions: int, districts: int) -> list[tuple[int, np.ndarray]]:
    return district_frames(world, list(world.training_dates)[:sessions], districts, 1)


def session_data(world: World, index: int, date: str, dsi_cfg: DsiConfig, seed: int,
                 shard: int = 0) -> SessionData:
    """Session `index` cut exactly as `experiment.world_tasks` cuts it (splits.cut_session;
    with [dsi] districts, only the frames of the session's district, cut_region_session: the
    class-incremental protocol), for one S2 Pattern; with `shards` > 1, every shards-th train
    and test frame from `shard` on (the shards of a session are disjoint and together the
    whole cut). With [dsi] buffer the features are ACIL-REG's ReLU(x B)."""
    if not 0 <= shard < dsi_cfg.shards:
        raise ValueError(f"shard {shard} outside 0..{dsi_cfg.shards - 1}")
    X = world.descriptors(date, dsi_cfg.backbone)
    y = class_labels(world, date, dsi_cfg)
    cut = dict(seed=seed, train_per_session=dsi_cfg.train_per_session,
               test_per_session=dsi_cfg.test_per_session)
    if dsi_cfg.districts:
        district, keep = _districts(world, dsi_cfg.sessions, dsi_cfg.districts)[index]
        tr, te = cut_region_session(X.shape[0], index, keep, **cut)
        if tr.size == 0 or te.size == 0:
            raise ValueError(f"session {date} has no train or test frames in district "
                             f"{district}")
    else:
        tr, te = cut_session(X.shape[0], index, **cut)
    k = dsi_cfg.shards
    tr, te = tr[shard::k], te[shard::k]
    X_tr, X_te = X[tr].copy(), X[te].copy()
    if dsi_cfg.buffer:
        phi = _buffer(X.shape[1], dsi_cfg.buffer, dsi_cfg.buffer_seed)
        return SessionData(phi(X_tr), y[tr], phi(X_te), y[te], date, tr, X_tr)
    return SessionData(X_tr, y[tr], X_te, y[te], date, tr, X_tr)


def targets(data: SessionData, teacher: Labeller | None,
            tau: float | None) -> tuple[np.ndarray, np.ndarray, int]:
    """(X, targets, admitted) of a unit: ground-truth labels, or the teacher's P filtered by
    H(P) < tau (Appendix A, D_filtered)."""
    if teacher is None:
        return data.X_train, data.y_train, data.y_train.size
    assert data.train_frames is not None and data.descriptors_train is not None
    P = teacher.probs(data.date, data.train_frames, data.descriptors_train)
    keep = np.ones(len(P), bool) if tau is None else entropy_filter(P, tau)
    return data.X_train[keep], P[keep], int(keep.sum())


def min_class_count(d: DsiConfig) -> int:
    """The hold-back a node applies: only when no feature row may leave it (holdback.py)."""
    return 1 if d.allow_raw else d.min_class_count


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


@dataclass
class Reference:
    """The centralised batch of App. A: every released training frame pooled."""

    pooled: Statistics  # what the fleet's W must equal: the released samples
    admitted: Statistics  # every admitted sample, released or still held back
    tests: list[tuple[Any, Any]]  # every unit's test frames
    withheld: dict[int, int]  # node index -> samples it still holds back at the end


def reference(world: World, d: DsiConfig, seed: int, units: list[int], *,
              ccl_cfg: object = None) -> Reference:
    """Rebuild, in-process and from the same seed, what the nodes observed: each node's
    units in order through the same teacher, entropy filter and hold-back (holdback.py),
    then one Statistics over the released samples (and one over all admitted ones)."""
    dates = world.training_dates
    C = num_classes(world, d)
    assignment = d.assignment()
    teachers = {k: labeller(world, d, seed, k, ccl_cfg) for k in sorted(set(assignment.values()))}
    holds = {k: HoldBack(min_class_count(d), C) for k in sorted(set(assignment.values()))}
    released: list[tuple[np.ndarray, np.ndarray]] = []
    admitted: list[tuple[np.ndarray, np.ndarray]] = []
    tests = []
    for u in sorted(units):
        i, shard = d.unit(u)
        data = session_data(world, i, dates[i], d, seed, shard)
        tests.append((data.X_test, data.y_test))
        X, Y, _ = targets(data, teachers[assignment[u]], d.tau)
        admitted.append((X, Y))
        released.append(holds[assignment[u]].step(X, Y))
    dim = feature_dim(world, d)
    return Reference(_pool(dim, C, released), _pool(dim, C, admitted), tests,
                     {k: h.held for k, h in holds.items()})


def _pool(dim: int, classes: int, parts: list[tuple[np.ndarray, np.ndarray]]) -> Statistics:
    out = Statistics(dim, classes, keep_raw=False)
    if parts:
        out.update(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
    return out


def centralised(world: World, d: DsiConfig, seed: int, units: list[int], *,
                ccl_cfg: object = None) -> tuple[Statistics, list[tuple[Any, Any]]]:
    """(the pooled released samples, every unit's test frames): `reference` in short."""
    ref = reference(world, d, seed, units, ccl_cfg=ccl_cfg)
    return ref.pooled, ref.tests


def rel_diff(A: np.ndarray, B: np.ndarray) -> float:
    """max |A - B| / max |B| (0 when both are 0)."""
    scale = float(np.max(np.abs(B))) if B.size else 0.0
    diff = float(np.max(np.abs(A - B))) if A.size else 0.0
    return diff / scale if scale > 0 else diff
