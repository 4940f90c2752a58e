"""A robot's lazy view of the world's sessions: only the sessions it asks for are ever built."""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from bus_sim.world import World


class LazySessions(Mapping[str, tuple[np.ndarray, np.ndarray]]):
    """date -> (X embedding CPMs, y classes) over the 25 training sessions, in date order.

    The learning engine indexes sessions 0..24 by date; a robot process only ever reads its
    own session, so no other session is built (no data crosses the bus, none is simulated
    needlessly).
    """

    def __init__(self, world: World) -> None:
        self.world = world
        self._dates = list(world.training_dates)
        self._cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def __getitem__(self, date: str) -> tuple[np.ndarray, np.ndarray]:
        if date not in self._dates:
            raise KeyError(date)
        if date not in self._cache:
            self._cache[date] = self.world.features(date)
        return self._cache[date]

    def __iter__(self) -> Iterator[str]:
        return iter(self._dates)

    def __len__(self) -> int:
        return len(self._dates)
