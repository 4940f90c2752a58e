"""The spatial grid of pose keys: a pose travels on the key of its grid cell (side
`range_m / cells_per_range`), so a robot hears only the robots of the cells its radio disc
touches (docs/protocol.md, "Poses on spatial keys").

The radio is a disc: a robot within `range_m` of position p lies in a cell that meets the
closed disc of radius `range_m` around p (`reach`), so no robot outside those cells can be in
range. Finer cells follow the disc more closely (fewer robots heard) for more key
expressions to subscribe to: at 1 cell per range at most the 3 x 3 around, at 3 (the
default) 41-45, at 4 about 67.
"""

from __future__ import annotations

import math
import re

NEW = "new"  # the "now" chunk of a robot's first pose (it joined this tick): everyone hears it
_CELL_RE = re.compile(r"^(-?\d{1,9})_(-?\d{1,9})$")
MAX_INDEX = 10**9 - 1  # |i|, |j|: a campus of 10^9 cells of the smallest side

Cell = tuple[int, int]


def cell_of(x: float, y: float, side: float) -> Cell:
    """The cell (i, j) holding position (x, y) m on a grid of `side` m."""
    if not (math.isfinite(x) and math.isfinite(y)) or not side > 0:
        raise ValueError(f"cell_of({x!r}, {y!r}, side={side!r}): finite position, side > 0")
    i, j = math.floor(x / side), math.floor(y / side)
    if abs(i) > MAX_INDEX or abs(j) > MAX_INDEX:
        raise ValueError(f"position ({x:g}, {y:g}) m is off the grid of side {side:g} m")
    return i, j


def chunk(c: Cell) -> str:
    """A cell as one key chunk: `<i>_<j>`."""
    return f"{c[0]}_{c[1]}"


def parse_chunk(text: str) -> Cell:
    """The cell of a key chunk `<i>_<j>`; ValueError for anything else."""
    m = _CELL_RE.match(text)
    if m is None:
        raise ValueError(f"not a cell chunk: {text!r} (expected <i>_<j>)")
    return int(m.group(1)), int(m.group(2))


def is_chunk(text: str) -> bool:
    return _CELL_RE.match(text) is not None


def reach(x: float, y: float, range_m: float, side: float) -> set[Cell]:
    """Every cell that meets the closed disc of radius `range_m` around (x, y): where a robot
    in range of one at (x, y) can be. A hair wider than the disc (1e-9 relative), so that
    rounding never leaves out a cell holding a robot exactly at the range."""
    r = range_m * (1 + 1e-9) + 1e-9
    r2 = r * r
    i0, i1 = cell_of(x - r, y - r, side), cell_of(x + r, y + r, side)
    out = set()
    for i in range(i0[0], i1[0] + 1):
        dx = max(i * side - x, 0.0, x - (i + 1) * side)
        for j in range(i0[1], i1[1] + 1):
            dy = max(j * side - y, 0.0, y - (j + 1) * side)
            if dx * dx + dy * dy <= r2:
                out.add((i, j))
    return out
