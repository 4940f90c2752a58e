"""The grid of spatial pose keys: every robot within range of a position lies in a cell that
position reaches (the radio is a disc), also exactly at the range and across the origin."""

from __future__ import annotations

import math
import random

import pytest

from protocol import cells


@pytest.mark.parametrize("per_range", [1, 2, 4, 8])
def test_every_robot_in_range_is_in_a_reached_cell(per_range):
    rng = random.Random(per_range)
    r = 50.0
    side = r / per_range
    for _ in range(3000):
        x, y = rng.uniform(-400, 400), rng.uniform(-400, 400)
        a = rng.uniform(0, 2 * math.pi)
        d = r if rng.random() < 0.3 else rng.uniform(0, r)  # exactly at the range, often
        qx, qy = x + d * math.cos(a), y + d * math.sin(a)
        if math.dist((x, y), (qx, qy)) > r:
            continue  # rounding put it just outside: not in range
        assert cells.cell_of(qx, qy, side) in cells.reach(x, y, r, side)
    # and no cell beyond the disc: at 1 cell per range, the 3 x 3 around at most
    assert len(cells.reach(25.0, 25.0, r, r)) <= 9
    assert len(cells.reach(7.0, 3.0, r, side)) < (2 * per_range + 2) ** 2


def test_chunks_and_bad_positions():
    assert cells.chunk((-3, 12)) == "-3_12" and cells.parse_chunk("-3_12") == (-3, 12)
    assert cells.cell_of(-0.5, 49.99, 50.0) == (-1, 0)
    for bad in ("3", "3_", "a_1", "1_2_3", "new", ""):
        with pytest.raises(ValueError):
            cells.parse_chunk(bad)
    for x in (math.nan, math.inf):
        with pytest.raises(ValueError):
            cells.cell_of(x, 0.0, 50.0)
    with pytest.raises(ValueError):
        cells.cell_of(1e300, 0.0, 1.0)  # off the grid
