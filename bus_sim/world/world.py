"""World: the campus, its place partitions and the 27 sessions, all from (config, seed)."""

from __future__ import annotations

import functools

import numpy as np

from .appearance import AppearanceModel, draw_conditions
from .campus import Campus, default_campus
from .config import WorldConfig
from .descriptors import BACKBONES, simulated_descriptors
from .embedding import EmbeddingModel
from .geo import EMBEDDING_DATE, NCLT_DATES, TEST_DATE, latlon_to_local, local_to_latlon
from .partitions import CPlanet, Grid, S2Partition
from .session import Session
from .threads import single_thread
from .trajectory import build_trajectory

# Purpose tags mixed into per-session seeds, so each stream is independent.
_TRAJ, _COND, _RENDER, _DESC, _EMBED_NOISE = 1, 2, 3, 4, 5


class World:
    """Cheap to construct; sessions, features and descriptors are built on demand and memoised."""

    def __init__(self, cfg: WorldConfig | None = None, seed: int = 0) -> None:
        cfg = WorldConfig() if cfg is None else cfg
        if not isinstance(cfg, WorldConfig):
            raise TypeError(f"cfg must be a WorldConfig, got {type(cfg).__name__}")
        if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative int, got {seed!r}")
        self.cfg = cfg
        self.seed = int(seed)
        self.campus: Campus = default_campus(cfg.segment_duration_s)
        self.grid = Grid.from_points(self.campus.dense_points(), cfg.grid_size, cfg.grid_margin_m,
                                     all_cells=cfg.grid_classes == "all")
        self.dates: list[str] = list(NCLT_DATES)
        self.embedding_date: str = EMBEDDING_DATE
        self.test_date: str = TEST_DATE
        self.training_dates: list[str] = [
            d for d in self.dates if d not in (EMBEDDING_DATE, TEST_DATE)
        ]
        self._sessions: dict[str, Session] = {}
        self._source = None
        if cfg.source == "nclt":
            from .nclt import NcltSource

            self._source = NcltSource(cfg)
        elif cfg.source == "features":
            from .features_file import FeaturesSource

            self._source = FeaturesSource(cfg.features_path)

    # ------------------------------------------------------------------ basics
    @property
    def num_classes(self) -> int:
        """|C|: non-empty cells of the grid_size x grid_size grid (every cell with
        grid_classes = "all")."""
        return self.grid.num_classes

    @property
    def available_dates(self) -> list[str]:
        """Dates that have frames: all 27 when simulated; those present on disk or in the file
        for real-data sources (session() of another date raises ValueError)."""
        if self._source is None:
            return list(self.dates)
        return [d for d in self.dates if self._source.has(d)]

    def session_id(self, date: str) -> int:
        """Paper's session id 0..24 (training sessions in date order)."""
        self._check_date(date)
        if date not in self.training_dates:
            raise ValueError(f"{date} is the embedding or test session, it has no training id")
        return self.training_dates.index(date)

    def _check_date(self, date: str) -> int:
        if date not in self.dates:
            raise ValueError(f"unknown session date {date!r}; expected one of the 27 NCLT dates")
        return self.dates.index(date)

    def _rng(self, date: str, purpose: int, extra: int = 0) -> np.random.Generator:
        idx = self._check_date(date)
        return np.random.default_rng(np.random.SeedSequence([self.seed, idx, purpose, extra]))

    @functools.cached_property
    def _appearance(self) -> AppearanceModel:
        return AppearanceModel(self.cfg, self.seed)

    # ------------------------------------------------------------------ sessions
    def session(self, date: str) -> Session:
        """All frames of one session (built from the seed, or loaded from real data)."""
        self._check_date(date)
        if date not in self._sessions:
            with single_thread():
                if self._source is not None:
                    self._sessions[date] = self._real_session(date)
                else:
                    self._sessions[date] = self._simulated_session(date)
        return self._sessions[date]

    def _simulated_session(self, date: str) -> Session:
        cond = draw_conditions(date, self._rng(date, _COND), self.cfg.obs_dim)
        tr = build_trajectory(self.campus, self.cfg, date, cond.start_hour, self._rng(date, _TRAJ),
                              district_only=date in self.training_dates)
        obs, scene = self._appearance.render(
            tr.x, tr.y, tr.heading, tr.hours, cond, self._rng(date, _RENDER)
        )
        lat, lon = local_to_latlon(tr.x, tr.y)
        return Session(
            date=date, t=tr.utime.astype(np.float64) * 1e-6, x=tr.x, y=tr.y, lat=lat, lon=lon,
            heading=tr.heading, label=self.grid.labels(tr.x, tr.y), obs=obs, scene=scene,
        )

    def _real_session(self, date: str) -> Session:
        f = self._source.frames(date)  # dict: t, x, y, heading, obs (lat/lon optional)
        x, y = f["x"], f["y"]
        if "lat" in f:
            lat, lon = f["lat"], f["lon"]
        else:
            lat, lon = local_to_latlon(x, y)
        return Session(
            date=date, t=f["t"], x=x, y=y, lat=lat, lon=lon, heading=f["heading"],
            label=self.grid.labels(x, y), obs=f["obs"], scene=None,
        )

    # ------------------------------------------------------------------ embedding (Sec. IV-A)
    @functools.cached_property
    def embedding_model(self) -> EmbeddingModel:
        s = self.session(self.embedding_date)
        c = self.cfg
        labels = s.label
        if c.embed_label_noise > 0.0:  # difficulty knob: poor place supervision of the embedding
            rng = self._rng(self.embedding_date, _EMBED_NOISE)
            wrong = rng.random(len(labels)) < c.embed_label_noise
            labels = labels.copy()
            labels[wrong] = rng.integers(self.num_classes, size=int(wrong.sum()))
        with single_thread():
            return EmbeddingModel(
                s.obs, labels, self.num_classes, hidden=c.embed_hidden, epochs=c.embed_epochs,
                lr=c.embed_lr, weight_decay=c.embed_weight_decay,
                temperature=c.embed_temperature, seed=self.seed,
            )

    def features(self, date: str) -> tuple[np.ndarray, np.ndarray]:
        """(X float32 [n, num_classes] = embedding CPM, y int64 [n] grid labels)."""
        s = self.session(date)
        model = self.embedding_model
        with single_thread():
            return model(s.obs), s.label.copy()

    # ------------------------------------------------------------------ 4,096-d descriptors
    def descriptors(self, date: str, backbone: str) -> np.ndarray:
        """float32 [n, descriptor_dim], L2-normalised (Appendix A). Simulated qualities, or the
        descriptors of a features file / NCLT images for real-data sources."""
        s = self.session(date)
        if self._source is not None:
            return self._source.descriptors(date, backbone, s.obs)
        if backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)}")
        rng = self._rng(date, _DESC, extra=sorted(BACKBONES).index(backbone))
        with single_thread():
            return simulated_descriptors(s.obs, s.scene, backbone, self.cfg.descriptor_dim,
                                         self.seed, rng)

    # ------------------------------------------------------------------ S2 and cplanet
    @functools.cached_property
    def _reference_xy(self) -> np.ndarray:
        """Reference traversal: the real track at one frame per frame_period_s (all segments)."""
        c = self.campus
        idx = np.concatenate([np.arange(a, b) for a, b in c.segments])
        step = max(1, int(round(self.cfg.frame_period_s)))
        idx = idx[::step]
        return np.c_[c.x[idx], c.y[idx]]

    @functools.lru_cache(maxsize=8)  # noqa: B019 - one World lives per process
    def _s2(self, pattern: int) -> S2Partition:
        pats = self.cfg.s2_patterns
        if not isinstance(pattern, int) or not 1 <= pattern <= len(pats):
            raise ValueError(f"S2 pattern must be an int in 1..{len(pats)}, got {pattern!r}")
        p = pats[pattern - 1]
        xy = self._reference_xy
        lat, lon = local_to_latlon(xy[:, 0], xy[:, 1])
        return S2Partition(lat, lon, xy, p.level, p.min_samples)

    def s2_num_classes(self, pattern: int) -> int:
        return self._s2(pattern).num_classes

    def s2_labels(self, date: str, pattern: int) -> np.ndarray:
        """int64 class ids under S2 Pattern `pattern` (1-based, Appendix A Stage I)."""
        part = self._s2(pattern)
        s = self.session(date)
        return part.labels(s.lat, s.lon, np.c_[s.x, s.y])

    @functools.lru_cache(maxsize=8)  # noqa: B019
    def _cplanet(self, level: int, m: int) -> CPlanet:
        return CPlanet(self._reference_xy, level, m)

    def cplanet_labels(self, date: str, level: int | None = None,
                       partitions: int | None = None) -> np.ndarray:
        """int64 [n, M]: per frame the tuple (s_1..s_M) of cell ids in M shifted S2 partitions."""
        level = self.cfg.cplanet_level if level is None else int(level)
        m = self.cfg.cplanet_partitions if partitions is None else int(partitions)
        if not 10 <= level <= 22 or m < 1:
            raise ValueError(f"cplanet needs level in 10..22 and partitions >= 1, got {level}, {m}")
        s = self.session(date)
        return self._cplanet(level, m).labels(np.c_[s.x, s.y])

    def cplanet_num_classes(self, level: int | None = None,
                            partitions: int | None = None) -> list[int]:
        level = self.cfg.cplanet_level if level is None else int(level)
        m = self.cfg.cplanet_partitions if partitions is None else int(partitions)
        return self._cplanet(level, m).num_classes()


__all__ = ["World", "latlon_to_local", "local_to_latlon"]
