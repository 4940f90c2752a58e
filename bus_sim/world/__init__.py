"""Simulated world on the real NCLT campus: sessions, place classes, embeddings, descriptors."""

from .config import S2Pattern, WorldConfig
from .geo import EMBEDDING_DATE, NCLT_DATES, TEST_DATE, latlon_to_local, local_to_latlon
from .session import Session
from .world import World

__all__ = [
    "EMBEDDING_DATE", "NCLT_DATES", "TEST_DATE", "S2Pattern", "Session", "World", "WorldConfig",
    "latlon_to_local", "local_to_latlon",
]
