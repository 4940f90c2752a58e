"""The real campus: the NCLT 2012-01-08 GPS track in the local frame, smoothed, in segments."""

from __future__ import annotations

import functools
import gzip
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .geo import latlon_to_local

GPS_FILE = "gps_2012-01-08.csv.gz"
RESAMPLE_HZ = 1.0  # the road geometry is kept at 1 Hz (GPS runs at ~8 Hz with metre noise)
SMOOTH_S = 5  # moving-average window (s): removes GPS jitter, keeps corners of campus paths
MIN_SPEED = 0.2  # m/s; slower stretches are the robot standing still and are dropped
MAX_SPEED = 3.0  # m/s; the Segway drives ~1-2 m/s, faster 1 Hz motion is a GPS glitch
MAX_GAP_S = 1.5  # s without a fix (the log runs at ~8 Hz)
MAX_JUMP_M = 5.0  # m between consecutive fixes (~0.12 s apart)


def read_gps_csv(path_or_text: str | bytes) -> np.ndarray:
    """Parse an NCLT gps.csv (no header; utime, mode, nsat, lat, lon, alt, track, speed)."""
    if isinstance(path_or_text, bytes):
        lines = path_or_text.decode().splitlines()
    else:
        with open(path_or_text) as fh:
            lines = fh.read().splitlines()
    rows = [ln.split(",") for ln in lines if ln.strip()]
    if not rows:
        raise ValueError("gps csv is empty")
    if any(len(r) != 8 for r in rows):
        raise ValueError(
            "gps csv rows must have 8 columns: utime,mode,nsat,lat,lon,alt,track,speed"
        )
    try:
        return np.array(rows, dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"gps csv holds a non-numeric value ({e})") from e


@functools.lru_cache(maxsize=1)
def bundled_gps() -> np.ndarray:
    """The real 2012-01-08 GPS log shipped with the package, as a float64 [n, 8] array."""
    blob = resources.files("bus_sim.world").joinpath("data").joinpath(GPS_FILE).read_bytes()
    return read_gps_csv(gzip.decompress(blob))


@dataclass(frozen=True)
class Campus:
    """Smoothed, moving-only real track (1 Hz) and its time segments."""

    t: np.ndarray  # base time (s since track start), moving samples only
    x: np.ndarray  # north (m), NCLT local frame
    y: np.ndarray  # east (m)
    segments: tuple[tuple[int, int], ...]  # [start, stop) index ranges into t/x/y
    raw_x: np.ndarray  # every raw fix converted (for plots and tests)
    raw_y: np.ndarray

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        return float(self.x.min()), float(self.x.max()), float(self.y.min()), float(self.y.max())

    def dense_points(self, step_m: float = 0.5) -> np.ndarray:
        """Points every step_m along the road polyline (within segments; cell occupancy)."""
        out = []
        for a, b in self.segments:
            px, py = self.x[a:b], self.y[a:b]
            d = np.r_[0.0, np.cumsum(np.hypot(np.diff(px), np.diff(py)))]
            s = np.arange(0.0, d[-1] + 1e-9, step_m)
            out.append(np.c_[np.interp(s, d, px), np.interp(s, d, py)])
        return np.concatenate(out)


def build_campus(gps: np.ndarray, segment_duration_s: float) -> Campus:
    """Resample the GPS log to 1 Hz, smooth, drop stationary stretches, cut into segments."""
    ok = np.isfinite(gps[:, 3]) & np.isfinite(gps[:, 4])
    g = gps[ok]
    order = np.argsort(g[:, 0], kind="stable")
    g = g[order]
    t_raw = (g[:, 0] - g[0, 0]) * 1e-6
    keep = np.r_[True, np.diff(t_raw) > 0]
    g, t_raw = g[keep], t_raw[keep]
    rx, ry = latlon_to_local(g[:, 3], g[:, 4])
    t = np.arange(0.0, t_raw[-1], 1.0 / RESAMPLE_HZ)
    x = np.interp(t, t_raw, rx)
    y = np.interp(t, t_raw, ry)
    # Samples bridging a GPS outage (> MAX_GAP_S without a fix) or a jump (> MAX_JUMP_M between
    # consecutive fixes) are not road: they are dropped, which also cuts the segment there.
    seg = np.clip(np.searchsorted(t_raw, t, side="right") - 1, 0, len(t_raw) - 2)
    gap = np.diff(t_raw)[seg] > MAX_GAP_S
    jump = np.hypot(np.diff(rx), np.diff(ry))[seg] > MAX_JUMP_M
    k = np.ones(SMOOTH_S) / SMOOTH_S
    xs = np.convolve(np.pad(x, SMOOTH_S // 2, mode="edge"), k, mode="valid")
    ys = np.convolve(np.pad(y, SMOOTH_S // 2, mode="edge"), k, mode="valid")
    speed = np.hypot(np.gradient(xs), np.gradient(ys)) * RESAMPLE_HZ
    moving = (speed >= MIN_SPEED) & (speed <= MAX_SPEED) & ~gap & ~jump
    t, xs, ys = t[moving], xs[moving], ys[moving]
    # Segments: consecutive moving stretches, cut every segment_duration_s of driving.
    breaks = np.flatnonzero(np.diff(t) > 1.5 / RESAMPLE_HZ) + 1
    bounds = np.r_[0, breaks, len(t)]
    per = max(2, int(round(segment_duration_s * RESAMPLE_HZ)))
    segs: list[tuple[int, int]] = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        for s in range(a, b, per):
            e = min(s + per, b)
            if e - s >= 5:  # drop stubs shorter than 5 s of driving
                segs.append((int(s), int(e)))
    return Campus(t=t, x=xs, y=ys, segments=tuple(segs), raw_x=rx, raw_y=ry)


@functools.lru_cache(maxsize=4)
def default_campus(segment_duration_s: float) -> Campus:
    """Campus from the bundled real GPS log (cached per process)."""
    return build_campus(bundled_gps(), segment_duration_s)
