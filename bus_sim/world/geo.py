"""NCLT geography: the 27 session dates and the NCLT local frame (lat/lon <-> x north, y east)."""

from __future__ import annotations

import numpy as np

# The 27 NCLT sessions in date order (Carlevaris-Bianco et al., IJRR 2016).
NCLT_DATES: tuple[str, ...] = (
    "2012-01-08", "2012-01-15", "2012-01-22", "2012-02-02", "2012-02-04", "2012-02-05",
    "2012-02-12", "2012-02-18", "2012-02-19", "2012-03-17", "2012-03-25", "2012-03-31",
    "2012-04-29", "2012-05-11", "2012-05-26", "2012-06-15", "2012-08-04", "2012-08-20",
    "2012-09-28", "2012-10-28", "2012-11-04", "2012-11-16", "2012-11-17", "2012-12-01",
    "2013-01-10", "2013-02-23", "2013-04-05",
)
EMBEDDING_DATE = "2012-04-29"  # paper Sec. V: training session of the embedding model
TEST_DATE = "2012-08-04"  # paper Sec. V: test session

# Origin and ellipsoid of the NCLT local frame (NCLT devkit, gps_to_local).
LAT0_DEG = 42.293227
LON0_DEG = -83.709657
RE = 6378135.0
RP = 6356750.0


def _radii(lat0: float) -> tuple[float, float]:
    d = (RE * np.cos(lat0)) ** 2 + (RP * np.sin(lat0)) ** 2
    rns = (RE * RP) ** 2 / d**1.5
    rew = RE**2 / np.sqrt(d)
    return float(rns), float(rew)


def latlon_to_local(lat_rad: np.ndarray, lon_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NCLT local frame: x = sin(lat-lat0)*rns (north), y = sin(lon-lon0)*rew*cos(lat0) (east)."""
    lat0, lon0 = np.deg2rad(LAT0_DEG), np.deg2rad(LON0_DEG)
    rns, rew = _radii(lat0)
    x = np.sin(np.asarray(lat_rad, dtype=np.float64) - lat0) * rns
    y = np.sin(np.asarray(lon_rad, dtype=np.float64) - lon0) * rew * np.cos(lat0)
    return x, y


def local_to_latlon(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact inverse of latlon_to_local (radians)."""
    lat0, lon0 = np.deg2rad(LAT0_DEG), np.deg2rad(LON0_DEG)
    rns, rew = _radii(lat0)
    lat = np.arcsin(np.clip(np.asarray(x, dtype=np.float64) / rns, -1, 1)) + lat0
    lon = np.arcsin(np.clip(np.asarray(y, dtype=np.float64) / (rew * np.cos(lat0)), -1, 1)) + lon0
    return lat, lon


def day_of_year(date: str) -> int:
    """Day of year (1..366) of an ISO date string."""
    import datetime as _dt

    return _dt.date.fromisoformat(date).timetuple().tm_yday


def sun_elevation_deg(date: str, local_hour):
    """Solar elevation (deg) on the NCLT campus at local hour(s); declination/hour-angle model."""
    doy = day_of_year(date)
    decl = np.deg2rad(23.44) * np.sin(2 * np.pi * (284 + doy) / 365.0)
    # Local solar time: Ann Arbor is ~-83.7 deg, i.e. ~0.58 h behind its zone meridian (-75 deg);
    # hours here are local standard time, good enough for a lighting level.
    solar_hour = np.asarray(local_hour, dtype=np.float64) + (LON0_DEG + 75.0) / 15.0
    ha = np.deg2rad(15.0 * (solar_hour - 12.0))
    phi = np.deg2rad(LAT0_DEG)
    s = np.sin(phi) * np.sin(decl) + np.cos(phi) * np.cos(decl) * np.cos(ha)
    return np.rad2deg(np.arcsin(np.clip(s, -1, 1)))
