"""Features file: descriptors from any VPR model (NetVLAD, MixVPR, AnyLoc, ...) + poses + session.

Format: one NumPy .npz with
  descriptors  float [n, D]    finite (need not be normalised; World L2-normalises)
  session      str   [n]       NCLT date of each row, e.g. "2012-01-08"
  and positions, exactly one of
  x, y         float [n]       NCLT local frame, metres (x north, y east)
  lat, lon     float [n]       degrees (WGS84)
  optional
  t            float [n]       UNIX time, s (default: row order, 1 s apart)
  heading      float [n]       rad, 0 = north, pi/2 = east (default: from consecutive positions)
  backbone     str   []        name of the model that produced the descriptors
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .geo import NCLT_DATES, latlon_to_local, local_to_latlon

FORMAT_VERSION = 1


@dataclass(frozen=True)
class FeaturesFile:
    descriptors: np.ndarray  # float32 [n, D]
    session: np.ndarray  # str [n]
    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    heading: np.ndarray | None
    backbone: str


def write_features_file(path: str | Path, descriptors: np.ndarray, session, *, x=None, y=None,
                        lat=None, lon=None, t=None, heading=None, backbone: str = "unknown"
                        ) -> None:
    """Write a features file (validated by reading it back before returning)."""
    out: dict[str, np.ndarray] = {
        "descriptors": np.asarray(descriptors, dtype=np.float32),
        "session": np.asarray(session, dtype=str),
        "backbone": np.asarray(str(backbone)),
        "format_version": np.asarray(FORMAT_VERSION),
    }
    for k, v in (("x", x), ("y", y), ("lat", lat), ("lon", lon), ("t", t), ("heading", heading)):
        if v is not None:
            out[k] = np.asarray(v, dtype=np.float64)
    _validate(out, str(path))
    with open(path, "wb") as fh:
        np.savez(fh, **out)


def _validate(z: dict, where: str) -> FeaturesFile:
    def need(k):
        if k not in z:
            raise ValueError(f"features file {where}: missing required array {k!r}")
        return np.asarray(z[k])

    d = need("descriptors")
    if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0:
        raise ValueError(f"features file {where}: descriptors must be [n, D] with n, D > 0, "
                         f"got shape {d.shape}")
    if not np.issubdtype(d.dtype, np.number) or not np.isfinite(d).all():
        raise ValueError(f"features file {where}: descriptors must be finite numbers")
    n = d.shape[0]
    s = need("session").astype(str)
    if s.shape != (n,):
        raise ValueError(f"features file {where}: session must have shape ({n},), got {s.shape}")
    bad = sorted(set(s.tolist()) - set(NCLT_DATES))
    if bad:
        raise ValueError(f"features file {where}: session holds unknown NCLT dates {bad[:5]}")
    has_xy, has_ll = ("x" in z or "y" in z), ("lat" in z or "lon" in z)
    if has_xy == has_ll:
        raise ValueError(f"features file {where}: give positions as either x,y or lat,lon")
    keys = ("x", "y") if has_xy else ("lat", "lon")
    a, b = (need(k).astype(np.float64) for k in keys)
    for k, v in zip(keys, (a, b), strict=True):
        if v.shape != (n,) or not np.isfinite(v).all():
            raise ValueError(f"features file {where}: {k} must be {n} finite values")
    if has_xy:
        x, y = a, b
    else:
        if np.abs(a).max() > 90 or np.abs(b).max() > 180:
            raise ValueError(f"features file {where}: lat/lon must be degrees")
        x, y = latlon_to_local(np.deg2rad(a), np.deg2rad(b))
    if "t" in z:
        t = np.asarray(z["t"], dtype=np.float64)
        if t.shape != (n,) or not np.isfinite(t).all():
            raise ValueError(f"features file {where}: t must be {n} finite values")
    else:
        t = np.arange(n, dtype=np.float64)
    heading = None
    if "heading" in z:
        heading = np.asarray(z["heading"], dtype=np.float64)
        if heading.shape != (n,) or not np.isfinite(heading).all():
            raise ValueError(f"features file {where}: heading must be {n} finite values")
    backbone = str(np.asarray(z["backbone"])) if "backbone" in z else "unknown"
    return FeaturesFile(d.astype(np.float32), s, x, y, t, heading, backbone)


def load_features_file(path: str | Path) -> FeaturesFile:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"features file {p} does not exist")
    with np.load(p, allow_pickle=False) as z:
        return _validate({k: z[k] for k in z.files}, str(p))


class FeaturesSource:
    """World source backed by a features file."""

    def __init__(self, path: str) -> None:
        self.ff = load_features_file(path)

    def has(self, date: str) -> bool:
        return bool(np.any(self.ff.session == date))

    def frames(self, date: str) -> dict[str, np.ndarray]:
        ff = self.ff
        idx = np.flatnonzero(ff.session == date)
        if len(idx) == 0:
            raise ValueError(f"features file has no rows for session {date}")
        idx = idx[np.argsort(ff.t[idx], kind="stable")]
        x, y = ff.x[idx], ff.y[idx]
        if ff.heading is not None:
            h = ff.heading[idx]
        elif len(idx) > 1:
            h = np.mod(np.arctan2(np.gradient(y), np.gradient(x)), 2 * np.pi)
        else:
            h = np.zeros(1)
        lat, lon = local_to_latlon(x, y)
        return {"t": ff.t[idx], "x": x, "y": y, "lat": lat, "lon": lon, "heading": h,
                "obs": ff.descriptors[idx]}

    def descriptors(self, date: str, backbone: str, obs: np.ndarray) -> np.ndarray:
        if backbone not in ("file", self.ff.backbone):
            raise ValueError(f"features file holds {self.ff.backbone!r} descriptors; ask for "
                             f"backbone 'file' or {self.ff.backbone!r}, not {backbone!r}")
        return (obs / (np.linalg.norm(obs, axis=1, keepdims=True) + 1e-12)).astype(np.float32)
