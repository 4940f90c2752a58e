"""DSI node (robot side, in-process): filter, accumulate and emit numbered statistics messages.

The bus process around it (agents/) sends what ``flush`` returns (a protocol.stats body)
with the robot name; the aggregator feeds it to ``Aggregator.add(robot, msg.seq, msg)``. In
``"delta"`` mode each message carries the samples since the previous flush (the aggregator
must get every seq once); in ``"cumulative"`` mode each carries the whole history (lossy
links: the newest seq suffices).

With ``allow_raw=False`` only dense sums leave the node; with ``min_class_count=k`` a sample
enters an update only once its class is backed by k pending samples (holdback.py: Q's column
of a class with one sample is that sample's feature row).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol import stats as wire

from .aggregator import CUMULATIVE, DELTA
from .holdback import HoldBack
from .labels import entropy_filter, one_hot
from .statistics import Statistics, check_X, check_Y


class DsiNode:
    """One robot's local statistics and message sequence."""

    def __init__(
        self,
        robot: str,
        dim: int,
        classes: int,
        *,
        tau: float | None = None,
        mode: str = DELTA,
        allow_raw: bool = False,
        min_class_count: int = 1,
        keep_history: bool = True,
    ) -> None:
        if not isinstance(robot, str) or not robot:
            raise ValueError(f"robot must be a non-empty str, got {robot!r}")
        if mode not in (DELTA, CUMULATIVE):
            raise ValueError(f"mode must be {DELTA!r} or {CUMULATIVE!r}, got {mode!r}")
        if tau is not None and not np.isfinite(tau):
            raise ValueError(f"tau must be finite or None, got {tau}")
        self.robot, self.dim, self.classes = robot, int(dim), int(classes)
        self.tau, self.mode, self.allow_raw = tau, mode, allow_raw
        self.pending = Statistics(self.dim, self.classes)  # since the last flush (delta)
        # Everything released (cumulative messages, this robot's own W). A delta node that
        # needs neither saves its D x D floats (134 MB at D = 4,096) with keep_history=False.
        if mode == CUMULATIVE and not keep_history:
            raise ValueError("a cumulative node sends its history: keep_history must be True")
        self.history: Statistics | None = (Statistics(self.dim, self.classes) if keep_history
                                           else None)
        self.holdback = HoldBack(min_class_count, self.classes)
        self.seq = -1  # seq of the last emitted message
        self.last_message: wire.StatsBody | None = None  # for re-sends
        self.admitted = 0
        self.rejected = 0

    @property
    def withheld(self) -> int:
        """Admitted samples not yet released (their class is below min_class_count)."""
        return self.holdback.held

    def _add(self, X: np.ndarray, Y: np.ndarray) -> None:
        # Validate the whole batch first, so that a bad one changes no accumulator.
        check_Y(Y, check_X(X, self.dim).shape[0], self.classes)
        X, Y = self.holdback.step(X, Y)
        if Y.ndim == 1:
            Y = one_hot(Y, self.classes)
        self.pending.update(X, Y)
        if self.history is not None:
            self.history.update(X, Y)

    def observe_labels(self, X: Any, labels: Any) -> int:
        """Ground-truth variant: one-hot targets for every sample."""
        X = np.asarray(X)
        labels = np.asarray(labels)
        one_hot(labels, self.classes)  # validates the labels (range, dtype)
        if X.ndim != 2 or X.shape[0] != labels.shape[0]:
            raise ValueError(f"X {X.shape} and labels ({labels.shape[0]}) must have equal rows")
        self._add(X, labels.astype(np.int64))
        self.admitted += X.shape[0]
        return X.shape[0]

    def observe_teacher(self, X: Any, P: Any) -> int:
        """Teacher soft labels P(y|x), admitted only if H(P) < tau (App. A, D_filtered)."""
        X = np.asarray(X)
        P = np.asarray(P, dtype=np.float64)
        if X.ndim != 2 or P.ndim != 2 or X.shape[0] != P.shape[0]:
            raise ValueError(f"X {X.shape} and P {P.shape} must be 2-D with equal rows")
        mask = np.ones(X.shape[0], bool) if self.tau is None else entropy_filter(P, self.tau)
        self._add(X[mask], P[mask])
        self.admitted += int(mask.sum())
        self.rejected += int((~mask).sum())
        return int(mask.sum())

    def flush(self) -> wire.StatsBody | None:
        """The next statistics message (its `seq` numbers it), or None if nothing new was
        observed since the last flush."""
        if self.pending.count == 0:
            return None
        src = self.pending if self.mode == DELTA else self.history
        assert src is not None  # a cumulative node keeps its history (checked above)
        self.seq += 1
        msg = src.to_message(allow_raw=self.allow_raw, seq=self.seq)
        self.last_message = msg
        self.pending = Statistics(self.dim, self.classes)
        return msg
