"""`fleet world`: world.json (27 dates, sample counts, num_classes) + map PNG, repeatable."""

from __future__ import annotations

import json

from bus_sim.world import NCLT_DATES
from fleet.cli.world import load_world_scenario, world_command

SCENARIO = """
name = "world-test"
seed = 3
[world]
frame_period_s = 10.0
embed_epochs = 20
[ccl]
teachers = 3
"""


def test_world_command_writes_json_and_png_identically(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCENARIO)
    assert world_command(str(sc), str(tmp_path / "a")) == 0
    assert world_command(str(sc), str(tmp_path / "b")) == 0
    a = (tmp_path / "a" / "world.json").read_bytes()
    assert a == (tmp_path / "b" / "world.json").read_bytes()
    doc = json.loads(a)
    assert [s["date"] for s in doc["sessions"]] == list(NCLT_DATES)
    assert all(s["samples"] > 50 for s in doc["sessions"])
    assert 30 <= doc["num_classes"] <= 100 and doc["seed"] == 3
    roles = {s["date"]: s["role"] for s in doc["sessions"]}
    assert roles["2012-04-29"] == "embedding" and roles["2012-08-04"] == "test"
    assert [s["session_id"] for s in doc["sessions"] if s["role"] == "training"] == list(range(25))
    assert len(doc["s2_patterns"]) == 5
    png = (tmp_path / "a" / "world_map.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_world_command_rejects_bad_scenarios(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = 0\n[world]\ngrid_sise = 10\n")
    assert world_command(str(bad), str(tmp_path / "o")) == 2
    assert "grid_sise" in capsys.readouterr().err
    bad.write_text("seed = -4\n")
    assert world_command(str(bad), str(tmp_path / "o")) == 2
    bad.write_text("seed = [\n")
    assert world_command(str(bad), str(tmp_path / "o")) == 2
    assert world_command(str(tmp_path / "missing.toml"), str(tmp_path / "o")) == 2
    cfg, seed = load_world_scenario(None)
    assert seed == 0 and cfg.grid_size == 10


def test_world_command_on_a_features_file(tmp_path):
    import numpy as np

    from bus_sim.world.campus import bundled_gps
    from bus_sim.world.features_file import write_features_file

    g = bundled_gps()[::50][:600]
    rng = np.random.default_rng(0)
    sess = np.array(["2012-04-29", "2012-08-04", "2012-11-04"] * 200)
    write_features_file(tmp_path / "f.npz", rng.standard_normal((600, 16)), sess,
                        lat=np.rad2deg(g[:, 3]), lon=np.rad2deg(g[:, 4]), backbone="netvlad")
    sc = tmp_path / "s.toml"
    sc.write_text(f'seed = 0\n[world]\nsource = "features"\nfeatures_path = "{tmp_path / "f.npz"}"'
                  '\nembed_epochs = 5\n')
    assert world_command(str(sc), str(tmp_path / "o")) == 0
    doc = json.loads((tmp_path / "o" / "world.json").read_text())
    got = {s["date"]: s["samples"] for s in doc["sessions"]}
    assert got["2012-04-29"] == got["2012-08-04"] == got["2012-11-04"] == 200
    assert got["2012-01-08"] == 0 and len(got) == 27
    assert (tmp_path / "o" / "world_map.png").stat().st_size > 10_000
