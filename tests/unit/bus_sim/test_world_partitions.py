"""Place partitions: S2 Patterns 1..5 (min samples per class) and cplanet shifted tuples."""

from __future__ import annotations

import numpy as np
import pytest
import s2cell

from bus_sim.world import World, WorldConfig
from bus_sim.world.geo import local_to_latlon
from bus_sim.world.partitions import S2Partition, s2_cells


@pytest.fixture(scope="module")
def world() -> World:
    return World(WorldConfig(frame_period_s=2.0), seed=0)


def test_s2_cells_match_s2cell_library():
    lat, lon = np.deg2rad([42.293227, 42.2951]), np.deg2rad([-83.709657, -83.7102])
    ids = s2_cells(lat, lon, 17)
    assert int(ids[0]) == s2cell.lat_lon_to_cell_id(42.293227, -83.709657, 17)
    assert s2cell.cell_id_to_level(int(ids[1])) == 17


def test_s2_patterns_counts_and_min_samples(world):
    counts = [world.s2_num_classes(p) for p in range(1, 6)]
    pats = world.cfg.s2_patterns
    assert all(c >= 2 for c in counts)
    # Same min_samples: a finer level gives more classes; same level: a larger min gives fewer.
    assert counts[0] < counts[1] < counts[3]  # levels 16, 17, 18 at min 20
    assert counts[2] < counts[1] and counts[4] < counts[3]
    xy = world._reference_xy
    lat, lon = local_to_latlon(xy[:, 0], xy[:, 1])
    for p in range(1, 6):
        ref = world._s2(p).labels(lat, lon, xy)
        per_class = np.bincount(ref, minlength=counts[p - 1])
        # Every class holds at least the pattern's minimum of reference samples.
        assert per_class.min() >= pats[p - 1].min_samples
        lab = world.s2_labels(world.test_date, p)
        assert lab.dtype == np.int64 and lab.shape == (len(world.session(world.test_date)),)
        assert 0 <= lab.min() and lab.max() < counts[p - 1]
    np.testing.assert_array_equal(
        world.s2_labels(world.test_date, 2), World(world.cfg, seed=0).s2_labels(world.test_date, 2)
    )
    with pytest.raises(ValueError, match="S2 pattern"):
        world.s2_labels(world.test_date, 6)


def test_s2_sparse_cells_merge_upwards():
    # 30 points in one level-18 cell and 3 in a far one: with min 10 the sparse cell is merged.
    xy = np.r_[np.zeros((30, 2)) + [[1.0, 1.0]], np.zeros((3, 2)) + [[300.0, 300.0]]]
    lat, lon = local_to_latlon(xy[:, 0], xy[:, 1])
    part = S2Partition(lat, lon, xy, 18, 10)
    assert part.num_classes == 1
    np.testing.assert_array_equal(part.labels(lat, lon, xy), 0)
    with pytest.raises(ValueError, match="min_samples"):
        S2Partition(lat, lon, xy, 18, 1000)


def test_cplanet_tuples(world):
    M = world.cfg.cplanet_partitions
    lab = world.cplanet_labels(world.test_date)
    n = len(world.session(world.test_date))
    assert lab.shape == (n, M) and lab.dtype == np.int64
    sizes = world.cplanet_num_classes()
    assert len(sizes) == M
    for m in range(M):
        assert 0 <= lab[:, m].min() and lab[:, m].max() < sizes[m]
    # The shifted partitions cut the track at different places, so the tuple is finer than
    # any single partition: more distinct places than cells in the largest partition.
    n_tuples = len({tuple(r) for r in lab.tolist()})
    assert n_tuples > max(sizes)
    changes = np.diff(lab, axis=0) != 0
    assert not np.array_equal(changes[:, 0], changes[:, 1])
    other = world.cplanet_labels(world.test_date, level=16, partitions=3)
    assert other.shape == (n, 3)
    with pytest.raises(ValueError, match="cplanet"):
        world.cplanet_labels(world.test_date, level=40)
