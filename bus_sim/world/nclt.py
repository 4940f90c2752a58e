"""NCLT on-disk loader (placeholder until the full loader lands): raises a clear error."""

from __future__ import annotations


class NcltSource:
    def __init__(self, cfg) -> None:
        raise NotImplementedError("source = 'nclt' loader is being written")
