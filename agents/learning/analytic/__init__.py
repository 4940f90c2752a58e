"""Analytic (closed-form) continual learning and Distributed Statistic Integration (App. A)."""

from protocol.stats import StatsValidationError

from .aggregator import Aggregator
from .labels import entropy, entropy_filter, label_statistics, one_hot, softmax, teacher_statistics
from .node import DsiNode
from .statistics import Statistics

__all__ = [
    "Aggregator",
    "DsiNode",
    "Statistics",
    "StatsValidationError",
    "entropy",
    "entropy_filter",
    "label_statistics",
    "one_hot",
    "softmax",
    "teacher_statistics",
]
