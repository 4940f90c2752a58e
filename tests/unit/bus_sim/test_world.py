"""World: real campus frame, the 27 sessions, grid classes, determinism, features, descriptors."""

from __future__ import annotations

import datetime
import gzip
import hashlib
import subprocess
import sys
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus_sim.world import NCLT_DATES, World, WorldConfig, latlon_to_local, local_to_latlon
from bus_sim.world.appearance import foliage_level, snow_climatology
from bus_sim.world.campus import bundled_gps
from tests.helpers.paths import ROOT


@pytest.fixture(scope="module")
def world() -> World:
    return World(WorldConfig(), seed=0)


def _design_formula(lat, lon):
    """NCLT local frame exactly as written in DESIGN.md, independent of the package code."""
    lat0, lon0 = np.deg2rad(42.293227), np.deg2rad(-83.709657)
    re, rp = 6378135.0, 6356750.0
    d = (re * np.cos(lat0)) ** 2 + (rp * np.sin(lat0)) ** 2
    rns = (re * rp) ** 2 / d**1.5
    rew = re**2 / np.sqrt(d)
    return np.sin(lat - lat0) * rns, np.sin(lon - lon0) * rew * np.cos(lat0)


def test_bundled_gps_is_the_real_log_and_frame_matches_design():
    blob = resources.files("bus_sim.world").joinpath("data").joinpath("gps_2012-01-08.csv.gz")
    text = gzip.decompress(blob.read_bytes()).decode()
    assert text.startswith("1326030975784970,2,0,0.738156641316717,-1.46100971505042")
    g = bundled_gps()
    assert g.shape == (46447, 8)
    assert 91 * 60 < (g[-1, 0] - g[0, 0]) * 1e-6 < 93 * 60  # the 92-minute session
    x, y = latlon_to_local(g[:, 3], g[:, 4])
    ex, ey = _design_formula(g[:, 3], g[:, 4])
    np.testing.assert_allclose(x, ex, rtol=0, atol=1e-9)
    np.testing.assert_allclose(y, ey, rtol=0, atol=1e-9)
    # The campus is a few hundred metres across around the NCLT origin.
    assert -400 < x.min() < x.max() < 200 and -800 < y.min() < y.max() < 100
    lat, lon = local_to_latlon(x, y)
    np.testing.assert_allclose(lat, g[:, 3], atol=1e-12)
    np.testing.assert_allclose(lon, g[:, 4], atol=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.floats(-2000, 2000), st.floats(-2000, 2000))
def test_local_frame_round_trip(x, y):
    lat, lon = local_to_latlon(np.array([x]), np.array([y]))
    bx, by = latlon_to_local(lat, lon)
    assert abs(bx[0] - x) < 1e-6 and abs(by[0] - y) < 1e-6


def test_27_dates_in_order(world):
    assert world.dates == list(NCLT_DATES)
    assert len(world.dates) == 27 and world.dates == sorted(world.dates)
    assert world.dates[0] == "2012-01-08" and world.dates[-1] == "2013-04-05"
    assert world.embedding_date == "2012-04-29" and world.test_date == "2012-08-04"
    assert len(world.training_dates) == 25
    assert world.embedding_date not in world.training_dates
    assert world.test_date not in world.training_dates
    assert world.training_dates == sorted(world.training_dates)
    assert world.session_id("2012-01-08") == 0 and world.session_id("2013-04-05") == 24
    with pytest.raises(ValueError, match="unknown session date"):
        world.session("2012-01-09")
    with pytest.raises(ValueError, match="no training id"):
        world.session_id(world.test_date)


def test_grid_classes_deterministic_and_empty_cells(world):
    g = world.grid
    assert 30 <= world.num_classes <= 100
    table = g.cell_to_class
    assert table.shape == (100,)
    occ = np.flatnonzero(table >= 0)
    # Ids are the row-major ranks of the non-empty cells.
    np.testing.assert_array_equal(table[occ], np.arange(len(occ)))
    assert (table < 0).sum() == 100 - world.num_classes > 0
    np.testing.assert_array_equal(World(WorldConfig(), seed=5).grid.cell_to_class, table)
    # A point at the centre of an empty cell takes the nearest non-empty cell's class.
    cen = g.cell_centres()
    empty = int(np.flatnonzero(table < 0)[0])
    lab = g.labels(cen[empty : empty + 1, 0], cen[empty : empty + 1, 1])[0]
    d = ((cen[occ] - cen[empty]) ** 2).sum(1)
    assert lab == table[occ[np.argmin(d)]]
    # Points beyond the workspace are clipped to the border cells.
    assert g.labels(np.array([1e6]), np.array([-1e6]))[0] >= 0


def test_session_frames(world):
    s = world.session("2012-01-08")
    n = len(s)
    assert 1000 < n < 10000
    for a in (s.t, s.x, s.y, s.lat, s.lon, s.heading, s.label):
        assert a.shape == (n,)
    assert s.obs.shape == (n, world.cfg.obs_dim) and s.obs.dtype == np.float32
    assert s.label.dtype == np.int64 and s.label.min() >= 0
    assert s.label.max() < world.num_classes
    assert np.all(np.diff(s.t) > 0)
    day = datetime.datetime.fromtimestamp(s.t[0], tz=datetime.UTC).date().isoformat()
    assert day == "2012-01-08"
    x, y = latlon_to_local(s.lat, s.lon)
    np.testing.assert_allclose(x, s.x, atol=1e-6)
    np.testing.assert_allclose(y, s.y, atol=1e-6)
    assert np.all((s.heading >= 0) & (s.heading < 2 * np.pi))
    # Heading follows the direction of travel (NED yaw: x north, y east), up to noise/turns.
    step = np.arctan2(np.diff(s.y), np.diff(s.x))
    close = np.cos(step - s.heading[:-1]) > 0.7
    assert close.mean() > 0.8


def test_sessions_differ_in_route_and_appearance(world):
    a, b = world.session("2012-01-08"), world.session("2012-08-20")
    assert len(a) != len(b)
    # Season: leaf-on in August, none in January; snow the other way round.
    assert foliage_level("2012-08-20") > 0.95 > 0.05 > foliage_level("2012-01-08")
    assert snow_climatology("2012-01-22") > 0.9 and snow_climatology("2012-08-04") == 0.0


def test_determinism_same_and_different_seed(world):
    again = World(WorldConfig(), seed=0)
    d = "2012-02-12"
    s1, s2 = world.session(d), again.session(d)
    for f in ("t", "x", "y", "lat", "lon", "heading", "label", "obs"):
        np.testing.assert_array_equal(getattr(s1, f), getattr(s2, f))
    # Order independence: building other sessions first changes nothing (each robot process
    # builds only its own session).
    fresh = World(WorldConfig(), seed=0)
    fresh.session("2013-04-05")
    np.testing.assert_array_equal(fresh.session(d).obs, s1.obs)
    with pytest.raises(ValueError):
        s1.obs[0, 0] = 1.0  # memoised arrays are read-only
    other = World(WorldConfig(), seed=1).session(d)
    assert len(other) != len(s1) or not np.array_equal(other.x, s1.x)
    assert not np.allclose(other.obs[:100], s1.obs[:100])


def test_fresh_process_builds_identical_session(world):
    # A robot process builds its own session from (config, seed) alone.
    code = ("import hashlib; from bus_sim.world import World; s = World(seed=0).session("
            "'2012-03-17'); print(hashlib.sha256(s.obs.tobytes() + s.x.tobytes()).hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.strip()
    s = world.session("2012-03-17")
    assert out == hashlib.sha256(s.obs.tobytes() + s.x.tobytes()).hexdigest()
    assert world.available_dates == world.dates


def test_features_cpm_and_drift(world):
    X, y = world.features(world.test_date)
    n = len(world.session(world.test_date))
    assert X.shape == (n, world.num_classes) and X.dtype == np.float32
    assert y.dtype == np.int64 and y.shape == (n,)
    np.testing.assert_allclose(X.sum(1), 1.0, atol=1e-4)
    small = WorldConfig(frame_period_s=5.0, embed_epochs=20)  # same code path, 5x fewer frames
    Xa, _ = World(small, seed=0).features(world.test_date)
    Xb, _ = World(small, seed=0).features(world.test_date)
    np.testing.assert_array_equal(Xa, Xb)
    acc_test = (X.argmax(1) == y).mean()
    Xe, ye = world.features(world.embedding_date)
    acc_emb = (Xe.argmax(1) == ye).mean()
    # The embedding is a real but imperfect place classifier off its own session.
    assert 1.0 / world.num_classes * 5 < acc_test < acc_emb


def test_descriptors():
    w = World(WorldConfig(frame_period_s=4.0), seed=0)
    d = w.training_dates[3]
    n = len(w.session(d))
    outs = {}
    for b in ("netvlad", "anyloc", "mixvpr"):
        D = w.descriptors(d, b)
        assert D.shape == (n, 4096) and D.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0, atol=1e-5)
        outs[b] = D
    assert not np.allclose(outs["netvlad"][:10], outs["mixvpr"][:10])
    np.testing.assert_array_equal(w.descriptors(d, "anyloc"), outs["anyloc"])
    with pytest.raises(ValueError, match="unknown backbone"):
        w.descriptors(d, "resnet")


def test_world_rejects_bad_arguments():
    with pytest.raises(TypeError):
        World({"grid_size": 10})  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        World(WorldConfig(), seed=-1)
