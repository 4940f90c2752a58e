"""A living fleet across three hosts: network namespaces in a star around A, a `fleet hub` on
each, meshed over TLS (tests/helpers/netns_fleet.py); the supervisor and its world clock on A
with r00 and r01 forked from its zygote, r02 and r03 on B and r04 and r05 on C as `fleet
robot` services, each with its own credential, adopted by `fleet up --connect`.

- The run gives exactly the one-box numbers: every encounter, every exchange, the timeline
  and every robot's accuracies in results.json, the same as `fleet up` of the same scenario,
  seed and run id on one box.
- The link A-C cut for a while (in virtual time: from a tick to a later one, docs/fleet.md
  "Across hosts"): C's robots drop out of the fleet's view — their encounters with robots on
  A and B end `peer left` at the cut's first tick — and, healed, come back into the roster,
  where encounters across the link are served again (exchanges learned).

Skips (with the reason) where namespaces cannot be made (not root). Addresses 198.18.0.0/15
only, inside namespaces this module makes and always deletes (tests/helpers/netns.py).
"""

from __future__ import annotations

import json
import secrets
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from fleet import scenario
from tests.helpers.fleet_runs import fleet_cmd, run_fleet
from tests.helpers.live import configs, expected_encounters, live_scenario
from tests.helpers.netns_fleet import (
    await_robots,
    open_mesh,
    serve_robots,
    start_robots,
    three_hosts,
)
from tests.helpers.paths import ROOT

# Minutes under load: each test starts a fresh fleet (and the first also one on one box).
pytestmark = [pytest.mark.process, pytest.mark.timeout(1200)]

SUPERVISOR = ROOT / "tests" / "helpers" / "netns_supervisor.py"  # run by path, as root
PLACEMENT = {"r02": "b", "r03": "b", "r04": "c", "r05": "c"}  # r00, r01: spawned on a
WALL: dict[str, float] = {}


@pytest.fixture(scope="module")
def hosts():
    yield from three_hosts()


@pytest.fixture(scope="module")
def mesh(hosts, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multihost-living")
    return {**open_mesh(hosts, tmp), "scenario": live_scenario(tmp, "mh-living", duration=150)}


def _comparable(living: dict[str, Any]) -> dict[str, Any]:
    """What must be the same on one box and across hosts: every encounter and exchange, the
    timeline but its mid-run `sent_bytes` snapshot (answers sent before or after a status:
    timing), every robot's first and last accuracy, the counts, the references."""
    tl = living["timeline"]
    return {"timeline": [{k: v for k, v in p.items() if k != "sent_bytes"} for p in tl],
            "sent_final": tl[-1]["sent_bytes"],
            **{k: living[k] for k in ("encounters", "exchanges", "learned_from", "robots",
                                      "counts", "references")}}


def _up_on_a(hosts, mesh, sc: Path, run: str, out: Path) -> dict[str, Any]:
    t0 = time.monotonic()
    up = hosts.run("a", fleet_cmd("up", str(sc), "--connect", mesh["hub_a"], "--tls-ca",
                                  mesh["ca"], "--run-id", run, "--out", str(out), "--quiet"),
                   env=mesh["env"], timeout=800)
    WALL[out.name] = time.monotonic() - t0
    assert up.returncode == 0, up.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


def test_a_living_fleet_on_three_hosts_gives_exactly_the_one_box_numbers(hosts, mesh):
    tmp, sc = mesh["tmp"], mesh["scenario"]
    run = "mhl-" + secrets.token_hex(4)
    (tmp / "mh").mkdir()
    t0 = time.monotonic()  # B's and C's services prepare while the one-box run runs
    start_robots(hosts, mesh, sc, run, tmp / "mh", PLACEMENT)
    one = run_fleet("up", str(sc), "--run-id", run, "--out", str(tmp / "onebox"), "--quiet",
                    env={"FLEET_SECRET": mesh["env"]["FLEET_SECRET"]}, timeout=600)
    WALL["one box"] = time.monotonic() - t0
    assert one.returncode == 0, one.stderr[-3000:]
    ref = json.loads((tmp / "onebox" / "results.json").read_text())
    await_robots(hosts, mesh, run, PLACEMENT, "peer")
    WALL["services"] = time.monotonic() - t0
    res = _up_on_a(hosts, mesh, sc, run, tmp / "mh" / "run")
    assert res["status"] == "ok" and res["failures"] == [], res["failures"]
    robots = {r["id"]: r for r in res["robots"]}
    assert {r for r, v in robots.items() if v.get("adopted")} == set(PLACEMENT)
    assert len({r["pid"] for r in res["robots"]}) == 6
    fl, want = res["living"], ref["living"]
    assert want["counts"]["encounters"] >= 10 and want["counts"]["exchanges"] >= 10
    # encounters across hosts: robots on different hosts met, learned from each other
    host = {**PLACEMENT, "r00": "a", "r01": "a"}
    across = [e for e in fl["exchanges"] if host[e["student"]] != host[e["teacher"]]]
    assert len(across) >= 5 and all(e["outcome"] == "learned" for e in across)
    assert _comparable(fl) == _comparable(want)
    d = fl["discovery"]  # (poses handled: not compared, timing moves a few of them even on
    # one box: a robot drops what only the last tick needed only once the next begins)
    assert d["refused_poses"] == 0 and d["robots"] == 6
    led = res["ledger"]
    assert led["total_bytes"] == ref["ledger"]["total_bytes"]
    assert res["mcap"]["messages"] == led["total_messages"]
    print(f"\nwall time: one box {WALL['one box']:.1f} s (B's and C's services preparing "
          f"meanwhile, all seen from A after {WALL['services']:.1f} s), then fleet up "
          f"--connect {WALL['run']:.1f} s")


CUT, HEAL = 14, 22  # ticks: C is cut off from tick 14, back in the roster from tick 22


def _clipped(a: str, b: str, s: int, e: int) -> list[tuple[str, str, int, int]]:
    """What becomes of the trajectories' encounter (a, b, s, e) when C's robots are out of
    the fleet for ticks CUT .. HEAL - 1: unchanged if neither is on C; else the part before
    the cut (ending at CUT, `peer left`, if they were still in range) and the part after."""
    if PLACEMENT.get(a) != "c" and PLACEMENT.get(b) != "c":
        return [(a, b, s, e)]
    out = []
    if s < CUT:
        out.append((a, b, s, min(e, CUT)))
    if max(s, HEAL) < e:
        out.append((a, b, max(s, HEAL), e))
    return out


def test_a_cut_link_drops_its_far_side_out_of_the_fleet_and_the_healed_link_serves_it_again(
        hosts, mesh):
    tmp, sc = mesh["tmp"], mesh["scenario"]
    run = "cutl-" + secrets.token_hex(4)
    folder = tmp / "cut"
    folder.mkdir()
    t0 = time.monotonic()
    serve_robots(hosts, mesh, sc, run, folder, PLACEMENT, "peer")
    iface = hosts.links[frozenset(("a", "c"))].ends["a"]
    sup = hosts.run("a", [sys.executable, str(SUPERVISOR), str(sc), str(folder / "run"), run,
                          mesh["hub_a"], mesh["ca"], iface, str(CUT), str(HEAL), "r04,r05",
                          hosts.ns("c")], env=mesh["env"], timeout=800)
    WALL["cut and heal"] = time.monotonic() - t0
    assert sup.returncode == 0, sup.stderr[-3000:]
    assert f"cut {iface} before tick {CUT}" in sup.stderr
    assert f"healed {iface} before tick {HEAL}" in sup.stderr
    res = json.loads((folder / "run" / "results.json").read_text())
    assert res["status"] == "ok" and res["failures"] == [], res["failures"]
    # The clock says who left and came back, and when (typed, in results.json's faults).
    assert [(f["kind"], f["robot"], f["tick"]) for f in res["faults"]] == [
        ("left", "r04", CUT), ("left", "r05", CUT), ("back", "r04", HEAL),
        ("back", "r05", HEAL)]
    fl = res["living"]
    assert [p["robots"] for p in fl["timeline"]] == [
        4 if CUT <= t < HEAL else 6 for t in range(fl["ticks"])]
    # Every encounter is the trajectories' own, with C's robots out of the fleet for the
    # cut: A and B went on exactly; across the cut link the open encounters end `peer left`
    # at the cut (both sides say so), and new ones start when the link is back.
    f = scenario.load(sc)[0].living
    want = {x for e in expected_encounters(f, configs(f, None)) for x in _clipped(*e)}
    got = {(*e["robots"], e["start_t"], e["end_t"]): e for e in fl["encounters"]}
    assert set(got) == want
    assert all(e["views_agree"] for e in got.values())
    cut_off = [e for e in got.values() if e["end_t"] == CUT and _across(e["robots"])]
    assert len(cut_off) >= 2 and all(e["outcome"] == "peer left" for e in cut_off)
    healed = [e for e in got.values() if e["start_t"] >= HEAL and _across(e["robots"])]
    served = [x for e in healed for x in e["exchanges"] if x["outcome"] == "learned"]
    assert len(healed) >= 3 and len(served) >= 3  # served again across the healed link
    assert not [e for e in got.values() if CUT <= e["start_t"] < HEAL
                and {"r04", "r05"} & set(e["robots"])]
    # Every robot shut down over the bus at the end, C's too: they were back.
    robots = {r["id"]: r for r in res["robots"]}
    assert all(robots[r]["exit_code"] == 0 and robots[r]["logs"].startswith("copied")
               for r in PLACEMENT)
    d = fl["discovery"]
    assert d["robots"] == 6 and d["refused_poses"] == 0
    print(f"\nwall time: cut and heal on three hosts {WALL['cut and heal']:.1f} s (its run "
          f"{res['wall_seconds']:.1f} s)")


def _across(robots: list[str]) -> bool:
    """One robot on C, the other not: their link is the one cut."""
    return len({PLACEMENT.get(r) == "c" for r in robots}) == 2
