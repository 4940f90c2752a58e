"""Session: the frames one robot sees in one NCLT session (arrays of equal length)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Session:
    """Frames of one session. All arrays have length n = len(session)."""

    date: str
    t: np.ndarray  # float64 UNIX time (s)
    x: np.ndarray  # float64 north (m), NCLT local frame
    y: np.ndarray  # float64 east (m)
    lat: np.ndarray  # float64 radians
    lon: np.ndarray  # float64 radians
    heading: np.ndarray  # float64 rad, NED yaw (0 = north, pi/2 = east)
    label: np.ndarray  # int64 grid class id (0..num_classes-1)
    obs: np.ndarray  # float32 [n, d] raw observation (simulated, image backbone, or file)
    scene: np.ndarray | None = None  # float32 [n, d] appearance-invariant content (simulated only)

    def __post_init__(self) -> None:
        # Sessions are memoised and shared inside a World: freeze the arrays so that a caller
        # cannot silently change what every later caller sees (copy to modify).
        n = len(self.t)
        for name in ("t", "x", "y", "lat", "lon", "heading", "label", "obs", "scene"):
            a = getattr(self, name)
            if a is None:
                continue
            if len(a) != n:
                raise ValueError(f"session {self.date}: {name} has {len(a)} rows, t has {n}")
            a.flags.writeable = False

    def __len__(self) -> int:
        return len(self.t)

    @property
    def utime(self) -> np.ndarray:
        """int64 microseconds, as NCLT names its files."""
        return np.round(self.t * 1e6).astype(np.int64)
