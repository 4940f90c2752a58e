"""A living fleet as real robot processes over a loopback hub (`fleet up`): encounters exactly
when the trajectories say, the ledger equal to fleet.mcap, a robot-by-robot replay identical;
a robot killed mid-tick leaves the others' view by liveliness and its encounters end with a
clear outcome; a robot forked later from the zygote joins the running simulation."""

from __future__ import annotations

import json
import time

import pytest

from fleet import scenario
from recordings.mcap_io import iter_fleet
from tests.helpers.fleet_runs import pid_alive, run_fleet
from tests.helpers.live import configs, expected_encounters, live_scenario

pytestmark = pytest.mark.process

def results(out) -> dict:  # noqa: ANN001
    return json.loads((out / "results.json").read_text())


def no_process_left(res: dict) -> None:
    time.sleep(0.5)
    assert not [r["id"] for r in res["robots"] if pid_alive(r["pid"])]


@pytest.mark.timeout(900)
def test_fresh_interpreters_meet_as_the_trajectories_say_and_replay_identically(tmp_path):
    path = live_scenario(tmp_path, "live-e2e", zygote="false")
    out = tmp_path / "run"
    proc = run_fleet("up", str(path), "--out", str(out), "--quiet", timeout=800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(out)
    no_process_left(res)
    assert len({r["pid"] for r in res["robots"]}) == 6
    f = scenario.load(path)[0].living
    got = {(*e["robots"], e["start_t"], e["end_t"]) for e in res["living"]["encounters"]}
    assert got == expected_encounters(f, configs(f, None)) and len(got) >= 5
    refs = res["living"]["references"]  # floor and ceilings (issue 30), trained after the run
    starts = [r["top1_start"] for r in res["living"]["robots"]]
    assert refs["floor_top1"] == pytest.approx(sum(starts) / len(starts), abs=1e-4)
    assert 0 < refs["pooled_top1"] <= 1 and len(refs["robots"]) == 6
    assert all(1 <= r["contacts"] <= 6 for r in refs["robots"])
    assert refs["peak_to_end_drop"] >= 0 and refs["raw_rows_bytes"] > 0
    msgs = list(iter_fleet(out / "fleet.mcap"))
    assert res["ledger"]["total_messages"] == len(msgs) == res["mcap"]["messages"]
    assert res["ledger"]["total_bytes"] == sum(len(m.data) for m in msgs)
    rep = run_fleet("replay", str(out / "fleet.mcap"), "--exact", "--out",
                    str(tmp_path / "replay"), timeout=800)
    assert rep.returncode == 0 and "IDENTICAL" in rep.stderr, rep.stderr[-3000:]
    view = run_fleet("view", str(out / "fleet.mcap"), "-o", str(tmp_path / "run.rrd"))
    assert view.returncode == 0, view.stderr[-2000:]
    # fleet.mcap truncated (moved aside, a full disk): `fleet merge` keeps the complete
    # results.json and rebuilds the living section from the robots' own logs beside it.
    before = (out / "results.json").read_bytes()
    mcap = out / "fleet.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    merged = run_fleet("merge", str(out))
    assert merged.returncode == 0, merged.stderr[-2000:]
    assert (out / "results.json").read_bytes() == before
    again = json.loads((out / "results.merged.json").read_text())["living"]
    assert again["rebuilt_from_logs"] and again["timeline"] == res["living"]["timeline"]
    assert again["encounters"] == res["living"]["encounters"]


def _kill_time(f: scenario.Scenario, victim: str) -> float:
    """A tick at which `victim` is in an encounter (so one is open when it dies)."""
    fl = f.living
    for a, b, start, end in sorted(expected_encounters(fl, configs(fl, None)),
                                   key=lambda e: e[2]):
        if victim in (a, b) and end - start >= 3 and start >= 4:
            return (start + 1) * fl.tick_s
    raise AssertionError(f"{victim} meets nobody long enough in this scenario")


@pytest.mark.timeout(900)
def test_a_killed_robot_leaves_and_a_forked_robot_joins(tmp_path):
    probe = scenario.load(live_scenario(tmp_path, "probe", duration=300))[0]
    kill_at = _kill_time(probe, "r02")
    join_at = kill_at + 40
    events = (f'events = [{{kind = "kill", robot = "r02", at_s = {kill_at}}}, '
              f'{{kind = "join", robot = "r05", at_s = {join_at}}}]')
    path = live_scenario(tmp_path, "live-events", duration=300, events=events)
    out = tmp_path / "run"
    proc = run_fleet("up", str(path), "--out", str(out), "--quiet", timeout=800)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = results(out)
    no_process_left(res)
    fl, tick = res["living"], probe.living.tick_s
    pids = {r["id"]: r for r in res["robots"]}
    assert len({r["pid"] for r in res["robots"]}) == 6 and not res["failures"]
    assert pids["r02"]["exit_code"] == -9  # SIGKILL, and not counted as a failure
    kinds = {(e["kind"], e["robot"]) for e in res["faults"]}
    assert kinds == {("kill", "r02"), ("join", "r05")}
    # the others saw r02 leave: its open encounter ended "peer left" at its death's tick
    left = [e for e in fl["encounters"] if "r02" in e["robots"] and e["outcome"] == "peer left"]
    assert left and all(e["end_t"] == int(kill_at // tick) for e in left)
    assert all(e["end_t"] <= int(kill_at // tick) for e in fl["encounters"] if "r02" in
               e["robots"])
    # the rest went on to the end, r05 took part from its join tick on
    by_t = {p["t"]: p for p in fl["timeline"]}
    assert "r02" not in by_t[int(kill_at // tick) + 1]["classes_known"]
    assert "r05" not in by_t[int(join_at // tick) - 1]["classes_known"]
    assert "r05" in by_t[int(join_at // tick)]["classes_known"]
    assert set(by_t[max(by_t)]["classes_known"]) == {"r00", "r01", "r03", "r04", "r05"}
    assert max(by_t) == probe.living.ticks - 1
    rep = run_fleet("replay", str(out / "fleet.mcap"))
    assert rep.returncode == 2 and "robot by robot only" in rep.stderr
