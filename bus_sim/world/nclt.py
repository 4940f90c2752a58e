"""NCLT on-disk loader: ground truth, GPS and Ladybug3 images of the real dataset.

Accepted layouts under a root directory (first match wins), as the NCLT downloads unpack:
  ground truth  groundtruth_<date>.csv | groundtruth/groundtruth_<date>.csv
                (no header: utime, x, y, z, roll, pitch, yaw; NED, radians)
  GPS           <date>/sensor/gps.csv | sensor_data/<date>/gps.csv | <date>/gps.csv
  images        <date>/lb3/Cam<k>/<utime>.tiff | images/<date>/lb3/Cam<k>/<utime>.tiff
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from .campus import read_gps_csv
from .geo import latlon_to_local


def _first(root: Path, candidates: list[str]) -> Path | None:
    for c in candidates:
        p = root / c
        if p.exists():
            return p
    return None


def groundtruth_path(root: Path, date: str) -> Path | None:
    return _first(root, [f"groundtruth_{date}.csv", f"groundtruth/groundtruth_{date}.csv"])


def gps_path(root: Path, date: str) -> Path | None:
    return _first(root, [f"{date}/sensor/gps.csv", f"sensor_data/{date}/gps.csv",
                         f"{date}/gps.csv"])


def image_dir(root: Path, date: str, camera: int) -> Path | None:
    return _first(root, [f"{date}/lb3/Cam{camera}", f"images/{date}/lb3/Cam{camera}"])


def read_groundtruth(path: str | Path) -> dict[str, np.ndarray]:
    """Parse groundtruth_<date>.csv; rows with NaN (NCLT has a few) are dropped."""
    with open(path) as fh:
        rows = [ln.split(",") for ln in fh.read().splitlines() if ln.strip()]
    if not rows or any(len(r) != 7 for r in rows):
        raise ValueError(f"{path}: ground truth rows must have 7 columns "
                         "(utime, x, y, z, roll, pitch, yaw)")
    try:
        a = np.array(rows, dtype=np.float64)
    except ValueError as e:
        raise ValueError(f"{path}: ground truth holds a non-numeric value ({e})") from e
    a = a[np.isfinite(a).all(1)]
    a = a[np.argsort(a[:, 0], kind="stable")]
    if len(a) == 0:
        raise ValueError(f"{path}: no finite ground-truth rows")
    return {"utime": a[:, 0].astype(np.int64), "x": a[:, 1], "y": a[:, 2], "z": a[:, 3],
            "roll": a[:, 4], "pitch": a[:, 5], "yaw": a[:, 6]}


def read_gps(path: str | Path) -> dict[str, np.ndarray]:
    """Parse an NCLT gps.csv into utime and local-frame x, y (fixes without lat/lon dropped)."""
    g = read_gps_csv(str(path))
    g = g[np.isfinite(g[:, 3]) & np.isfinite(g[:, 4])]
    x, y = latlon_to_local(g[:, 3], g[:, 4])
    return {"utime": g[:, 0].astype(np.int64), "lat": g[:, 3], "lon": g[:, 4], "x": x, "y": y}


def list_images(directory: str | Path) -> tuple[np.ndarray, list[Path]]:
    """Sorted image utimes and paths of <utime>.tiff files in one camera directory."""
    d = Path(directory)
    items = []
    for p in d.iterdir():
        if p.suffix.lower() in (".tiff", ".tif") and p.stem.isdigit():
            items.append((int(p.stem), p))
    items.sort()
    return np.array([u for u, _ in items], dtype=np.int64), [p for _, p in items]


def subsample_times(utime: np.ndarray, period_s: float) -> np.ndarray:
    """Indices keeping one entry per period_s (the first at or after each tick)."""
    keep, nxt = [], None
    for i, u in enumerate(utime):
        if nxt is None or u >= nxt:
            keep.append(i)
            nxt = u + int(period_s * 1e6)
    return np.array(keep, dtype=np.int64)


def interp_pose(gt: dict[str, np.ndarray], utime: np.ndarray) -> tuple[np.ndarray, ...]:
    """Ground-truth x, y, yaw at the given times (yaw interpolated on the unwrapped angle)."""
    u = gt["utime"].astype(np.float64)
    q = utime.astype(np.float64)
    x = np.interp(q, u, gt["x"])
    y = np.interp(q, u, gt["y"])
    yaw = np.mod(np.interp(q, u, np.unwrap(gt["yaw"])), 2 * np.pi)
    return x, y, yaw


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ccl-fleet" / "nclt"


class NcltSource:
    """World source over real NCLT files: poses from ground truth (or GPS), observations =
    EfficientNet-Lite0 descriptors of camera `nclt_camera` images (cached on disk)."""

    backbone_name = "efficientnet-lite0"

    def __init__(self, cfg) -> None:
        self.root = Path(cfg.nclt_root)
        if not self.root.is_dir():
            raise ValueError(f"nclt_root {self.root} is not a directory")
        self.camera = cfg.nclt_camera
        self.period = cfg.frame_period_s
        self._backbone = None

    def has(self, date: str) -> bool:
        poses = groundtruth_path(self.root, date) or gps_path(self.root, date)
        return poses is not None and image_dir(self.root, date, self.camera) is not None

    def poses(self, date: str) -> dict[str, np.ndarray]:
        gp = groundtruth_path(self.root, date)
        if gp is not None:
            return read_groundtruth(gp)
        sp = gps_path(self.root, date)
        if sp is None:
            raise ValueError(f"NCLT {date}: neither groundtruth_{date}.csv nor gps.csv under "
                             f"{self.root}")
        g = read_gps(sp)
        yaw = np.arctan2(np.gradient(g["y"]), np.gradient(g["x"]))
        return {"utime": g["utime"], "x": g["x"], "y": g["y"], "yaw": yaw}

    def frames(self, date: str) -> dict[str, np.ndarray]:
        gt = self.poses(date)
        d = image_dir(self.root, date, self.camera)
        if d is None:
            raise ValueError(f"NCLT {date}: no images in {date}/lb3/Cam{self.camera}; the "
                             "observation needs images (or use a features file)")
        ut, paths = list_images(d)
        inside = (ut >= gt["utime"][0]) & (ut <= gt["utime"][-1])
        ut, paths = ut[inside], [p for p, k in zip(paths, inside, strict=True) if k]
        if len(ut) == 0:
            raise ValueError(f"NCLT {date}: no image time lies inside the pose time range")
        keep = subsample_times(ut, self.period)
        ut, paths = ut[keep], [paths[i] for i in keep]
        x, y, yaw = interp_pose(gt, ut)
        return {"t": ut.astype(np.float64) * 1e-6, "x": x, "y": y, "heading": yaw,
                "obs": self._embed(date, paths)}

    def _embed(self, date: str, paths: list[Path]) -> np.ndarray:
        key = hashlib.sha256("\n".join(str(p.resolve()) for p in paths).encode()).hexdigest()[:16]
        cache = _cache_dir() / f"{date}-cam{self.camera}-{key}.npy"
        if cache.is_file():
            return np.load(cache)
        from PIL import Image

        from .backbone import EfficientNetLite0

        if self._backbone is None:
            self._backbone = EfficientNetLite0()
        out = []
        for i in range(0, len(paths), 16):
            ims = [np.asarray(Image.open(p).convert("RGB")) for p in paths[i:i + 16]]
            out.append(self._backbone.embed(ims))
        feats = np.concatenate(out).astype(np.float32)
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.save(cache, feats)
        return feats

    def descriptors(self, date: str, backbone: str, obs: np.ndarray) -> np.ndarray:
        if backbone != self.backbone_name:
            raise ValueError(f"source 'nclt' has real {self.backbone_name!r} descriptors only; "
                             f"simulated backbone {backbone!r} needs source 'simulated'")
        return obs
