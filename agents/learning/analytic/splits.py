"""Train/test splits of a session by contiguous frame blocks, and the districts of a
class-incremental protocol (no torch: robots import it)."""

from __future__ import annotations

from typing import Any

import numpy as np

SESSION_CUT_TAG = 0xD51  # the cut of session i is seeded by [seed, i, SESSION_CUT_TAG]


def split_session(n: int, *, test_frac: float, block: int, rng: np.random.Generator):
    """Train/test frame indices from contiguous blocks of ``block`` frames (no neighbour
    frames shared between train and test, unlike a per-frame random split)."""
    starts = np.arange(0, n, block)
    order = rng.permutation(len(starts))
    n_test = max(1, int(round(test_frac * len(starts))))
    is_test = np.zeros(n, bool)
    for b in order[:n_test]:
        is_test[starts[b] : starts[b] + block] = True
    return np.flatnonzero(~is_test), np.flatnonzero(is_test)


def cut_session(n: int, index: int, *, seed: int, train_per_session: int,
                test_per_session: int, test_frac: float = 0.25,
                block: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The frames of session `index` (of `n`) a DSI run trains and tests on: blocks of `block`
    frames, `test_frac` of them test blocks, then up to `train_per_session` / `test_per_session`
    frames drawn from each side (sorted). Seeded by (seed, index) only, so the DSI engine,
    every DSI node and the centralised reference cut a session identically."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, SESSION_CUT_TAG]))
    tr, te = split_session(n, test_frac=test_frac, block=block, rng=rng)
    tr = np.sort(rng.choice(tr, min(train_per_session, tr.size), replace=False))
    te = np.sort(rng.choice(te, min(test_per_session, te.size), replace=False))
    return tr, te


def cut_region_session(n: int, index: int, keep: np.ndarray, *, seed: int,
                       train_per_session: int, test_per_session: int, test_frac: float = 0.25,
                       block: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """`cut_session` restricted to the frames where ``keep`` (bool [n]) holds: the same
    30-frame train/test blocks of the whole session, then up to `train_per_session` /
    `test_per_session` frames drawn among the kept frames of each side (sorted)."""
    keep = np.asarray(keep, dtype=bool)
    if keep.shape != (n,):
        raise ValueError(f"keep must be a bool mask of shape ({n},), got {keep.shape}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, SESSION_CUT_TAG]))
    tr, te = split_session(n, test_frac=test_frac, block=block, rng=rng)
    tr, te = tr[keep[tr]], te[keep[te]]
    tr = np.sort(rng.choice(tr, min(train_per_session, tr.size), replace=False))
    te = np.sort(rng.choice(te, min(test_per_session, te.size), replace=False))
    return tr, te


def group_classes_along_axis(xy: np.ndarray, labels: np.ndarray, classes: int,
                             groups: int) -> np.ndarray:
    """Group ``classes`` place classes into ``groups`` districts of the campus, for a
    class-incremental protocol: classes sorted by the position of their centroid along the
    principal axis of all positions ``xy`` [n, 2] (labelled ``labels`` [n]), then cut into
    contiguous runs of about equal frame count. Returns the district of each class, int64
    [classes] in 0..groups-1 (a class without frames joins district 0). No randomness."""
    xy, labels = np.asarray(xy, dtype=np.float64), np.asarray(labels)
    if xy.ndim != 2 or xy.shape[1] != 2 or labels.shape != (xy.shape[0],):
        raise ValueError(f"xy must be [n, 2] and labels [n], got {xy.shape}, {labels.shape}")
    if not 1 <= groups <= classes:
        raise ValueError(f"groups must be in 1..{classes} (the classes), got {groups}")
    if labels.size and (labels.min() < 0 or labels.max() >= classes):
        raise ValueError(f"labels outside [0, {classes})")
    centre = xy.mean(axis=0)
    axis = np.linalg.svd(xy - centre, full_matrices=False)[2][0]
    axis = axis if axis[np.argmax(np.abs(axis))] > 0 else -axis  # sign fixed: deterministic
    count = np.bincount(labels, minlength=classes).astype(np.float64)
    pos = np.zeros(classes)
    np.add.at(pos, labels, (xy - centre) @ axis)
    pos = np.divide(pos, count, out=np.zeros(classes), where=count > 0)
    order = np.argsort(pos, kind="stable")
    mass = count[order] / max(count.sum(), 1.0)
    mid = np.cumsum(mass) - mass / 2  # a class goes to the district holding its mid-mass
    group = np.empty(classes, dtype=np.int64)
    group[order] = np.minimum((mid * groups).astype(np.int64), groups - 1)
    return group


def district_frames(world: Any, dates: list[str], districts: int,
                    district_pattern: int) -> list[tuple[int, np.ndarray]]:
    """Per session of `dates` (date order): its district (sessions dealt to the districts in
    consecutive runs) and the mask of its frames inside that district (districts: groups of
    Pattern `district_pattern`'s classes along the campus's long axis)."""
    coarse = [world.s2_labels(d, district_pattern) for d in dates]
    xy = np.concatenate([np.c_[world.session(d).x, world.session(d).y] for d in dates])
    group = group_classes_along_axis(xy, np.concatenate(coarse),
                                     int(world.s2_num_classes(district_pattern)), districts)
    if np.unique(group).size != districts:
        raise ValueError(f"Pattern {district_pattern} cannot be cut into {districts} districts "
                         "of frames (one class holds too many); use fewer districts")
    out = []
    for i in range(len(dates)):
        district = i * districts // len(dates)
        out.append((district, group[coarse[i]] == district))
    return out
