"""NCLT on-disk loader (placeholder until the full loader lands): raises a clear error."""

from __future__ import annotations


class FeaturesSource:
    def __init__(self, cfg) -> None:
        raise NotImplementedError("source = 'features' loader is being written")
