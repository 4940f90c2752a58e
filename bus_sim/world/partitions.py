"""Place classes: the paper's 10x10 grid, S2 Patterns (Appendix A) and cplanet-style tuples."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import s2cell

from .geo import local_to_latlon


@dataclass(frozen=True)
class Grid:
    """size x size grid over the workspace bbox; only cells the real road crosses are classes.

    Cell index = row * size + col (row along x/north, col along y/east). Class ids are the ranks
    of the non-empty cells in that order, so they are deterministic. A point in an empty cell
    (pose noise, or real data off the 2012-01-08 road) takes the class of the nearest non-empty
    cell centre; points outside the workspace are clipped onto its border first.
    """

    size: int
    x0: float
    x1: float
    y0: float
    y1: float
    cell_to_class: np.ndarray  # int64 [size*size], -1 for empty cells

    @classmethod
    def from_points(cls, pts: np.ndarray, size: int, margin: float, *,
                    all_cells: bool = False) -> Grid:
        """`all_cells`: every cell is a class, id = cell index (the paper's size x size k-hot
        input); classes of cells no road crosses are never seen in any session."""
        x0, y0 = pts.min(0) - margin
        x1, y1 = pts.max(0) + margin
        g = cls(size, float(x0), float(x1), float(y0), float(y1), np.full(size * size, -1))
        if all_cells:
            return cls(size, g.x0, g.x1, g.y0, g.y1, np.arange(size * size, dtype=np.int64))
        occupied = np.unique(g.cell_index(pts[:, 0], pts[:, 1]))
        table = np.full(size * size, -1, dtype=np.int64)
        table[occupied] = np.arange(len(occupied))
        return cls(size, g.x0, g.x1, g.y0, g.y1, table)

    @property
    def num_classes(self) -> int:
        return int((self.cell_to_class >= 0).sum())

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        r = np.floor((np.asarray(x) - self.x0) / (self.x1 - self.x0) * self.size)
        c = np.floor((np.asarray(y) - self.y0) / (self.y1 - self.y0) * self.size)
        r = np.clip(r, 0, self.size - 1).astype(np.int64)
        c = np.clip(c, 0, self.size - 1).astype(np.int64)
        return r * self.size + c

    def cell_centres(self) -> np.ndarray:
        """[size*size, 2] centres (x, y) of all cells in cell-index order."""
        i = np.arange(self.size * self.size)
        r, c = i // self.size, i % self.size
        dx = (self.x1 - self.x0) / self.size
        dy = (self.y1 - self.y0) / self.size
        return np.c_[self.x0 + (r + 0.5) * dx, self.y0 + (c + 0.5) * dy]

    def labels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        cell = self.cell_index(x, y)
        lab = self.cell_to_class[cell]
        empty = lab < 0
        if empty.any():
            cen = self.cell_centres()
            occ = np.flatnonzero(self.cell_to_class >= 0)
            # Nearest non-empty cell centre to the empty cell's own centre (explicit rule).
            d = ((cen[cell[empty]][:, None, :] - cen[occ][None, :, :]) ** 2).sum(-1)
            lab[empty] = self.cell_to_class[occ[np.argmin(d, axis=1)]]
        return lab.astype(np.int64)


def s2_cells(lat_rad: np.ndarray, lon_rad: np.ndarray, level: int) -> np.ndarray:
    """S2 cell ids (uint64 as int64 bit pattern kept in Python ints -> object-free uint64)."""
    la, lo = np.rad2deg(lat_rad), np.rad2deg(lon_rad)
    return np.array(
        [s2cell.lat_lon_to_cell_id(float(a), float(b), level) for a, b in zip(la, lo, strict=True)],
        dtype=np.uint64,
    )


def _parent(cells: np.ndarray, level: int) -> np.ndarray:
    return np.array([s2cell.cell_id_to_parent_cell_id(int(c), level) for c in cells], np.uint64)


MAX_PROMOTE = 3  # a sparse cell is merged into its parent up to this many levels


class S2Partition:
    """S2 classes at `level` with at least `min_samples` reference samples per class.

    Built on a reference traversal of the real track: cells below min_samples are merged into
    their parent (up to MAX_PROMOTE levels up); what is still too sparse joins the class with
    the nearest centroid. Class ids are ranks of the class cell ids (deterministic).
    """

    def __init__(
        self, lat: np.ndarray, lon: np.ndarray, xy: np.ndarray, level: int, min_samples: int
    ) -> None:
        self.level = level
        self.min_samples = min_samples
        cells = s2_cells(lat, lon, level)
        token = cells.copy()
        for up in range(MAX_PROMOTE + 1):
            u, inv, cnt = np.unique(token, return_inverse=True, return_counts=True)
            small = cnt[inv] < min_samples
            if not small.any() or up == MAX_PROMOTE:
                break
            token[small] = _parent(token[small], level - up - 1)
        u, inv, cnt = np.unique(token, return_inverse=True, return_counts=True)
        big = cnt >= min_samples
        if not big.any():
            raise ValueError(f"S2 level {level}: no cell reaches min_samples={min_samples}")
        kept = u[big]
        cent = np.array([xy[inv == i].mean(0) for i in np.flatnonzero(big)])
        self.centroids = cent
        self.table: dict[int, int] = {int(c): i for i, c in enumerate(kept)}
        for i in np.flatnonzero(~big):  # leftovers -> nearest class centroid
            c = xy[inv == i].mean(0)
            self.table[int(u[i])] = int(np.argmin(((cent - c) ** 2).sum(1)))

    @property
    def num_classes(self) -> int:
        return len(self.centroids)

    def labels(self, lat: np.ndarray, lon: np.ndarray, xy: np.ndarray) -> np.ndarray:
        cells = s2_cells(lat, lon, self.level)
        out = np.empty(len(cells), dtype=np.int64)
        for i, c in enumerate(cells):
            c = int(c)
            lab = -1
            for up in range(MAX_PROMOTE + 1):
                tok = c if up == 0 else s2cell.cell_id_to_parent_cell_id(c, self.level - up)
                if tok in self.table:
                    lab = self.table[tok]
                    break
            if lab < 0:
                lab = int(np.argmin(((self.centroids - xy[i]) ** 2).sum(1)))
            out[i] = lab
        return out


def s2_edge_m(level: int) -> float:
    """Approximate S2 cell edge length (m) at a level (mean over the sphere)."""
    return float(np.sqrt(4 * np.pi * 6371000.0**2 / (6 * 4**level)))


class CPlanet:
    """M shifted S2 partitions (cplanet, Seo et al. 2018); a place = tuple (s_1..s_M) of cell ids.

    Partition m shifts every position by (m/M)*(edge, edge) metres before taking the S2 cell, so
    the M grids' boundaries interleave. Per partition, cells seen on the reference traversal
    get ids by rank of cell id; an unseen cell takes the nearest seen cell's id.
    """

    def __init__(self, xy_ref: np.ndarray, level: int, m: int):
        self.level, self.m = level, m
        self.edge = s2_edge_m(level)
        self.tables: list[dict[int, int]] = []
        self.cents: list[np.ndarray] = []
        for k in range(m):
            cells = self._cells(xy_ref, k)
            u, inv = np.unique(cells, return_inverse=True)
            self.tables.append({int(c): i for i, c in enumerate(u)})
            self.cents.append(np.array([xy_ref[inv == i].mean(0) for i in range(len(u))]))

    def _cells(self, xy: np.ndarray, k: int) -> np.ndarray:
        s = k / self.m * self.edge
        lat, lon = local_to_latlon(xy[:, 0] + s, xy[:, 1] + s)
        return s2_cells(lat, lon, self.level)

    def num_classes(self) -> list[int]:
        return [len(t) for t in self.tables]

    def labels(self, xy: np.ndarray) -> np.ndarray:
        out = np.empty((len(xy), self.m), dtype=np.int64)
        for k in range(self.m):
            cells = self._cells(xy, k)
            tab, cen = self.tables[k], self.cents[k]
            for i, c in enumerate(cells):
                lab = tab.get(int(c), -1)
                if lab < 0:
                    lab = int(np.argmin(((cen - xy[i]) ** 2).sum(1)))
                out[i, k] = lab
        return out
