"""One session's trajectory: a seeded route subset of the real track, with speed and pose noise."""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from .campus import Campus
from .config import WorldConfig

UTC_OFFSET_H = -5.0  # Ann Arbor, Eastern Standard Time (daylight saving ignored)
OU_CORR_S = 20.0  # correlation time of lateral offset and yaw jitter (s of driving)
TRANSIT_GAP_S = 10.0  # time between the end of one segment and the start of the next


@dataclass(frozen=True)
class Trajectory:
    utime: np.ndarray  # int64 microseconds (UNIX)
    hours: np.ndarray  # local hour of day (float)
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray  # rad, NED yaw: 0 = north (+x), pi/2 = east (+y)
    segment: np.ndarray  # int64 index of the campus segment each frame lies on


def _ou(rng: np.random.Generator, n: int, std: float, dt: float) -> np.ndarray:
    """Stationary Ornstein-Uhlenbeck samples with correlation time OU_CORR_S."""
    if n == 0 or std == 0.0:
        return np.zeros(n)
    a = np.exp(-dt / OU_CORR_S)
    e = rng.standard_normal(n) * std * np.sqrt(1 - a * a)
    out = np.empty(n)
    out[0] = rng.standard_normal() * std
    for i in range(1, n):
        out[i] = a * out[i - 1] + e[i]
    return out


def build_trajectory(
    campus: Campus, cfg: WorldConfig, date: str, start_hour: float, rng: np.random.Generator,
    *, district_only: bool = True,
) -> Trajectory:
    """`district_only`: whether `route_region` applies (training sessions; the embedding and
    test sessions always drive the whole campus)."""
    nseg = len(campus.segments)
    district = np.ones(nseg, bool)
    if district_only and cfg.route_region < 1.0:  # difficulty knob (default: no draw here)
        # A contiguous run of segments in track order (cyclic): the district this session
        # patrols. Two sessions then share only the overlap of their districts.
        width = max(1, int(np.ceil(cfg.route_region * nseg)))
        first = int(rng.integers(nseg))
        district[:] = False
        district[(first + np.arange(width)) % nseg] = True
    keep = (rng.random(nseg) < cfg.route_keep) & district
    if not keep.any():
        inside = np.flatnonzero(district)
        keep[inside[rng.integers(len(inside))]] = True
    reverse = rng.random(nseg) < cfg.reverse_prob
    speed = 1.0 + cfg.speed_jitter * rng.uniform(-1.0, 1.0)
    step = cfg.frame_period_s * speed  # base-track seconds advanced per frame
    xs, ys, hs, ts, sg = [], [], [], [], []
    clock = 0.0
    for k in np.flatnonzero(keep):
        a, b = campus.segments[k]
        bt = campus.t[a:b]
        s = np.arange(bt[0], bt[-1], step)
        if len(s) < 2:
            continue
        px = np.interp(s, bt, campus.x[a:b])
        py = np.interp(s, bt, campus.y[a:b])
        if reverse[k]:
            px, py = px[::-1], py[::-1]
        # Heading from the direction of travel (central differences).
        h = np.arctan2(np.gradient(py), np.gradient(px))
        xs.append(px)
        ys.append(py)
        hs.append(h)
        ts.append(clock + np.arange(len(s)) * cfg.frame_period_s)
        sg.append(np.full(len(s), k, dtype=np.int64))
        clock = ts[-1][-1] + TRANSIT_GAP_S
    x, y, h, te = (np.concatenate(v) for v in (xs, ys, hs, ts))
    n = len(x)
    # Pose noise: the robot does not follow the exact same line each session (lateral offset).
    lat = _ou(rng, n, cfg.pose_noise_m, cfg.frame_period_s)
    x = x - lat * np.sin(h)
    y = y + lat * np.cos(h)
    h = np.mod(h + _ou(rng, n, np.deg2rad(cfg.heading_noise_deg), cfg.frame_period_s), 2 * np.pi)
    day = _dt.datetime.fromisoformat(date).replace(tzinfo=_dt.UTC)
    t0 = day.timestamp() + (start_hour - UTC_OFFSET_H) * 3600.0
    utime = np.round((t0 + te) * 1e6).astype(np.int64)
    hours = start_hour + te / 3600.0
    return Trajectory(utime=utime, hours=hours, x=x, y=y, heading=h, segment=np.concatenate(sg))
