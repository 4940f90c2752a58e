"""Generative appearance model: smooth place fields + season, weather, lighting, dynamic objects.

obs = (1-u) [g (S(p_v) + f a_f F(p_v) + s a_s N(p_v)) + b l + kappa a_w w] + u r + sigma e
(documented in docs/world.md; every symbol is a WorldConfig field or follows from the seed).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from .config import WorldConfig
from .geo import day_of_year, sun_elevation_deg

N_FOURIER = 256  # random Fourier features per field (a Gaussian-process-like smooth field)


class SmoothField:
    """A vector field over the plane with a squared-exponential-like length scale (RFF)."""

    def __init__(self, rng: np.random.Generator, dim: int, lengthscale: float) -> None:
        self.omega = rng.standard_normal((2, N_FOURIER)) / lengthscale
        self.phase = rng.uniform(0.0, 2 * np.pi, N_FOURIER)
        self.amp = rng.standard_normal((N_FOURIER, dim)) * np.sqrt(2.0 / N_FOURIER)

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        return np.cos(pts @ self.omega + self.phase) @ self.amp  # unit variance per component


def foliage_level(date: str) -> float:
    """Leaf-on fraction in Ann Arbor: leaves out early May, fall by late October."""
    d = day_of_year(date)
    return float(1 / (1 + np.exp(-(d - 125) / 7.0)) * 1 / (1 + np.exp(-(295 - d) / 10.0)))


def snow_climatology(date: str) -> float:
    """Chance of snow cover, peaking in late January, zero from mid-April to mid-November."""
    d = day_of_year(date)
    return float(np.clip(np.cos(2 * np.pi * (d - 25) / 365.0), 0.0, 1.0) ** 0.7)


@dataclass(frozen=True)
class SessionConditions:
    """Per-session nuisance state drawn from the seed and the date."""

    date: str
    start_hour: float  # local standard time
    foliage: float  # 0..1
    snow: float  # 0..1
    cloud: float  # 0..1
    activity: float  # weekday 1.0, weekend 0.5 (people, cars on campus)
    weather_vec: np.ndarray  # per-session global appearance shift (haze, wet surfaces)


def draw_conditions(date: str, rng: np.random.Generator, obs_dim: int) -> SessionConditions:
    snow = snow_climatology(date) * rng.uniform(0.3, 1.0)
    weekday = _dt.date.fromisoformat(date).weekday() < 5
    return SessionConditions(
        date=date,
        start_hour=float(rng.uniform(9.0, 16.0)),
        foliage=foliage_level(date),
        snow=float(snow),
        cloud=float(rng.uniform(0.0, 1.0)),
        activity=1.0 if weekday else 0.5,
        weather_vec=rng.standard_normal(obs_dim),
    )


class AppearanceModel:
    """Shared (seeded) fields of the campus; renders observations for one session."""

    def __init__(self, cfg: WorldConfig, seed: int) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA77E]))
        d = cfg.obs_dim
        self.cfg = cfg
        self.fine = SmoothField(rng, d, cfg.place_lengthscale_m)
        self.coarse = SmoothField(rng, d, cfg.coarse_lengthscale_m)
        self.foliage = SmoothField(rng, d, cfg.place_lengthscale_m)
        self.snowf = SmoothField(rng, d, cfg.coarse_lengthscale_m)
        self.light_dir = rng.standard_normal(d)  # direction a brighter scene moves in

    def scene(self, x: np.ndarray, y: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """Appearance-invariant content S(p_v) at the viewed point p_v = p + L (cos h, sin h)."""
        L = self.cfg.look_ahead_m
        pv = np.c_[x + L * np.cos(heading), y + L * np.sin(heading)]
        return (self.fine(pv) + self.coarse(pv)) / np.sqrt(2.0)

    def render(
        self,
        x: np.ndarray,
        y: np.ndarray,
        heading: np.ndarray,
        hours: np.ndarray,
        cond: SessionConditions,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return (obs, scene) float32 arrays [n, obs_dim]."""
        c = self.cfg
        k = c.nuisance_scale  # difficulty: every appearance change scaled (1.0: unchanged)
        n = len(x)
        L = c.look_ahead_m
        pv = np.c_[x + L * np.cos(heading), y + L * np.sin(heading)]
        scene = self.scene(x, y, heading)
        content = (
            scene
            + c.foliage_amp * k * cond.foliage * self.foliage(pv)
            + c.snow_amp * k * cond.snow * self.snowf(pv)
        )
        # Lighting from the sun's elevation at each frame's hour, dimmed by clouds.
        elev = sun_elevation_deg(cond.date, hours)
        sun = np.sin(np.deg2rad(np.clip(elev, 0.0, 90.0))) * (1.0 - 0.6 * cond.cloud)
        level = sun - 0.35  # ~0 for an overcast mid-latitude noon
        gain = 1.0 + c.lighting_amp * k * level
        bias = c.lighting_amp * k * level
        obs = gain[:, None] * content + bias[:, None] * self.light_dir[None, :]
        obs = obs + c.weather_amp * k * cond.cloud * cond.weather_vec[None, :]
        # Dynamic objects: a share u of the view replaced by an unrelated object.
        occl = rng.random(n) < min(1.0, c.dynamic_rate * k) * cond.activity
        u = np.where(occl, rng.uniform(0.0, min(1.0, c.dynamic_strength * k), n), 0.0)
        r = rng.standard_normal((n, c.obs_dim))
        obs = (1.0 - u)[:, None] * obs + u[:, None] * r
        obs = obs + c.sensor_noise * k * rng.standard_normal((n, c.obs_dim))
        return obs.astype(np.float32), scene.astype(np.float32)
