"""Read a Rerun .rrd back as rows per entity (needs rerun and pyarrow: import it after
`pytest.importorskip("rerun")`)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader


def rows(rrd: Path) -> tuple[dict[str, list[dict]], set[str], int]:
    """Temporal rows per entity, every timeline seen, and the number of blueprint stores."""
    reader = RrdReader(str(rrd))
    out: dict[str, list[dict]] = defaultdict(list)
    timelines: set[str] = set()
    for chunk in reader.store().stream():
        timelines |= set(chunk.timeline_names)
        if not chunk.is_static:
            rb = chunk.to_record_batch()
            d = {n: (c.cast(pa.int64()) if pa.types.is_timestamp(c.type) else c).to_pylist()
                 for n, c in zip(rb.schema.names, rb.columns, strict=True)}
            keys = list(d)
            out[chunk.entity_path] += [dict(zip(keys, v, strict=True))
                                       for v in zip(*d.values(), strict=True)]
    return out, timelines, len(reader.blueprints())


def texts(entity_rows: list[dict]) -> list[tuple[int, str]]:
    return [(r["stage"], r["TextLog:text"][0]) for r in entity_rows]


def static_paths(rrd: Path) -> set[str]:
    """Entities with static data (the map, the totals, series styles)."""
    return {c.entity_path for c in RrdReader(str(rrd)).store().stream() if c.is_static}
