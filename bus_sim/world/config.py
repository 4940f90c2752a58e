"""WorldConfig: the scenario's [world] table (unknown keys rejected, ranges checked)."""

from __future__ import annotations

import hashlib
import json
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator


class S2Pattern(BaseModel):
    """One S2 class-assignment pattern (Appendix A, Stage I): S2 level + minimum samples/class."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    level: int = Field(ge=10, le=22)
    min_samples: int = Field(ge=1, le=100_000)


DEFAULT_S2_PATTERNS: tuple[S2Pattern, ...] = (
    S2Pattern(level=16, min_samples=20),
    S2Pattern(level=17, min_samples=20),
    S2Pattern(level=17, min_samples=60),
    S2Pattern(level=18, min_samples=20),
    S2Pattern(level=18, min_samples=60),
)


class WorldConfig(BaseModel):
    """All knobs of the world; every field defaulted, so WorldConfig() is the default world."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # --- data source ---------------------------------------------------------------------
    source: Literal["simulated", "nclt", "features"] = "simulated"
    nclt_root: str | None = None  # directory holding NCLT files (source = "nclt")
    features_path: str | None = None  # .npz features file (source = "features")
    nclt_camera: int = Field(default=1, ge=0, le=5)  # Ladybug3 camera used for images

    # --- sampling / trajectories ----------------------------------------------------------
    frame_period_s: float = Field(default=1.0, ge=0.2, le=30.0)  # one frame every N s
    segment_duration_s: float = Field(default=60.0, ge=10.0, le=1200.0)  # route building block
    route_keep: float = Field(default=0.7, ge=0.1, le=1.0)  # share of segments a session drives
    reverse_prob: float = Field(default=0.3, ge=0.0, le=1.0)  # segment driven the other way
    speed_jitter: float = Field(default=0.15, ge=0.0, le=0.5)  # per-session speed factor spread
    pose_noise_m: float = Field(default=1.0, ge=0.0, le=10.0)  # lateral path offset (OU), std
    heading_noise_deg: float = Field(default=5.0, ge=0.0, le=45.0)  # camera yaw jitter, std
    # Difficulty knob, route overlap between sessions (docs/world.md "Difficulty"): each session
    # drives only a contiguous district holding this share of the track's segments (1 = the
    # whole campus, today's world); smaller districts share fewer places between sessions.
    route_region: float = Field(default=1.0, ge=0.1, le=1.0)

    # --- place classes --------------------------------------------------------------------
    grid_size: int = Field(default=10, ge=2, le=50)  # paper: 10 x 10 grid (Sec. III)
    grid_margin_m: float = Field(default=1.0, ge=0.0, le=100.0)  # workspace bbox padding
    # "populated": only cells the road crosses are classes (64 at 10 x 10); "all": every cell
    # of the grid is a class (the paper's 10 x 10 = 100-dimensional k-hot input), empty cells
    # being classes nobody sees.
    grid_classes: Literal["populated", "all"] = "populated"
    s2_patterns: tuple[S2Pattern, ...] = DEFAULT_S2_PATTERNS  # Patterns 1..5
    cplanet_level: int = Field(default=17, ge=10, le=22)
    cplanet_partitions: int = Field(default=5, ge=1, le=32)  # M shifted partitions

    # --- appearance generative model (docs/world.md) ----------------------------------------
    obs_dim: int = Field(default=64, ge=8, le=1024)  # raw observation dimension
    look_ahead_m: float = Field(default=8.0, ge=0.0, le=50.0)  # camera looks this far ahead
    place_lengthscale_m: float = Field(default=12.0, ge=1.0, le=200.0)  # fine scene structure
    coarse_lengthscale_m: float = Field(default=40.0, ge=1.0, le=500.0)  # district structure
    foliage_amp: float = Field(default=0.8, ge=0.0, le=5.0)  # leaves on/off (season)
    snow_amp: float = Field(default=1.0, ge=0.0, le=5.0)  # snow cover (season + weather)
    weather_amp: float = Field(default=0.4, ge=0.0, le=5.0)  # clouds/rain per session
    lighting_amp: float = Field(default=0.5, ge=0.0, le=5.0)  # sun elevation -> gain/bias
    dynamic_rate: float = Field(default=0.1, ge=0.0, le=1.0)  # P(frame occluded by object)
    dynamic_strength: float = Field(default=0.6, ge=0.0, le=1.0)  # max occluded share
    sensor_noise: float = Field(default=0.3, ge=0.0, le=5.0)  # white noise per frame
    # Difficulty knob, appearance nuisance: one factor on every appearance change above
    # (season, weather, lighting, dynamic objects, sensor noise); 1 = today's world.
    nuisance_scale: float = Field(default=1.0, ge=0.0, le=5.0)

    # --- generic embedding model (paper Sec. IV-A) ------------------------------------------
    embed_hidden: int = Field(default=64, ge=8, le=4096)
    embed_epochs: int = Field(default=100, ge=1, le=10_000)
    embed_lr: float = Field(default=0.01, gt=0.0, le=1.0)
    embed_weight_decay: float = Field(default=1e-4, ge=0.0, le=1.0)
    embed_temperature: float = Field(default=1.0, gt=0.0, le=100.0)  # CPM softmax temperature
    # Difficulty knob, embedding quality: the share of the embedding session's frames whose
    # training label is a random place (a generic classifier trained with poor place
    # supervision); 0 = today's world.
    embed_label_noise: float = Field(default=0.0, ge=0.0, le=0.95)

    # --- simulated 4,096-d VPR descriptors (Appendix A) -------------------------------------
    descriptor_dim: int = Field(default=4096, ge=16, le=16384)

    @field_validator("s2_patterns")
    @classmethod
    def _five_patterns(cls, v: tuple[S2Pattern, ...]) -> tuple[S2Pattern, ...]:
        if len(v) < 1:
            raise ValueError("s2_patterns must hold at least one pattern")
        return v

    @model_validator(mode="after")
    def _source_paths(self) -> WorldConfig:
        if self.source == "nclt" and not self.nclt_root:
            raise ValueError("source = 'nclt' needs nclt_root (directory of NCLT files)")
        if self.source == "features" and not self.features_path:
            raise ValueError("source = 'features' needs features_path (.npz features file)")
        if self.coarse_lengthscale_m < self.place_lengthscale_m:
            raise ValueError("coarse_lengthscale_m must be >= place_lengthscale_m")
        return self

    def digest(self) -> str:
        """Stable hash of the config (cache key)."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
