"""A fleet across three hosts: network namespaces linked by veth pairs, a `fleet hub` on each,
meshed over TLS; the student on host A, teachers as `fleet robot` services on hosts B and C.

- The CCL run gives exactly the one-box run's numbers (stage rows, every message but its send
  time), the ledger equals fleet.mcap, and `fleet replay --exact` of the multi-host
  recording says IDENTICAL.
- The link A-C cut before stage 2 (teacher2 is on C): that encounter fails within its query
  timeout, the run reports it and goes on; healed before stage 3 (teacher3 is on C too), the
  next encounter succeeds.

Skips (with the reason) where namespaces cannot be made (not root). Addresses 198.18.0.0/15
only, inside namespaces this module makes and always deletes (tests/helpers/netns.py).
"""

from __future__ import annotations

import json
import re
import secrets
import shutil
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from protocol.envelope import decode
from tests.helpers.fleet_runs import fleet_cmd, replace_exactly, run_fleet, small_scenario
from tests.helpers.netns_fleet import open_mesh, serve_robots, three_hosts
from tests.helpers.paths import ROOT

SUPERVISOR = ROOT / "tests" / "helpers" / "netns_supervisor.py"  # run by path, as root
pytestmark = [pytest.mark.process, pytest.mark.timeout(900)]  # a loaded box: 600 s was hit once

PLACEMENT = {"teacher1": "b", "teacher2": "c", "teacher3": "c"}  # student0: spawned on a
WALL: dict[str, float] = {}


@pytest.fixture(scope="module")
def hosts():
    yield from three_hosts()


@pytest.fixture(scope="module")
def mesh(hosts, tmp_path_factory):
    """A hub per host, meshed (tests/helpers/netns_fleet.py), and the small CCL scenario."""
    tmp = tmp_path_factory.mktemp("multihost")
    return {**open_mesh(hosts, tmp), "scenario": small_scenario(tmp)}


def _messages(mcap: Path) -> list[tuple]:
    """Every message of a recording but its send time, in order."""
    out = []
    with open(mcap, "rb") as fh:
        for _, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            env, _ = decode(msg.data)
            out.append((channel.topic, env.kind, env.src, env.dst, env.seq, env.stage,
                        bytes(env.body)))
    return sorted(out)


def test_three_hosts_give_exactly_the_one_box_numbers(hosts, mesh):
    tmp, sc = mesh["tmp"], mesh["scenario"]
    run = "mh-" + secrets.token_hex(4)
    t0 = time.monotonic()
    one = run_fleet("up", str(sc), "--run-id", run, "--out", str(tmp / "onebox"), "--quiet",
                    env={"FLEET_SECRET": mesh["env"]["FLEET_SECRET"]})
    WALL["one box"] = time.monotonic() - t0
    assert one.returncode == 0, one.stderr[-3000:]
    (tmp / "mh").mkdir()
    t0 = time.monotonic()
    serve_robots(hosts, mesh, sc, run, tmp / "mh", PLACEMENT, "teacher")
    WALL["services"] = time.monotonic() - t0
    up = hosts.run("a", fleet_cmd("up", str(sc), "--connect", mesh["hub_a"], "--tls-ca",
                                  mesh["ca"], "--run-id", run, "--out", str(tmp / "mh" / "run"),
                                  "--quiet"),
                   env=mesh["env"], timeout=400)
    WALL["three hosts"] = time.monotonic() - t0
    assert up.returncode == 0, up.stderr[-3000:]
    out = tmp / "mh" / "run"
    res = json.loads((out / "results.json").read_text())
    ref = json.loads((tmp / "onebox" / "results.json").read_text())
    assert res["status"] == "ok" and res["failures"] == []
    assert res["stages"] == ref["stages"] and len(res["stages"]) == 4  # every number
    robots = {r["id"]: r for r in res["robots"]}
    assert not robots["student0"].get("adopted")  # spawned on A: the one missing
    assert all(robots[t]["adopted"] and robots[t]["logs"].startswith("copied")
               for t in PLACEMENT)
    led = res["ledger"]
    assert led["total_messages"] == led["received_messages"] > 0 and led["lost_messages"] == 0
    assert led["total_bytes"] == led["received_bytes"] == ref["ledger"]["total_bytes"]
    assert res["mcap"]["messages"] == led["total_messages"]
    assert res["mcap"]["bytes"] == led["total_bytes"]
    assert _messages(out / "fleet.mcap") == _messages(tmp / "onebox" / "fleet.mcap")
    replay = run_fleet("replay", str(out / "fleet.mcap"), "--exact", "--quiet")
    assert replay.returncode == 0 and "IDENTICAL" in replay.stderr, replay.stderr[-3000:]
    # docs/deploy.md, logs on other machines: copy each robot's files in, fleet merge.
    again = tmp / "mh" / "reassembled"
    shutil.copytree(out, again)
    for robot, h in PLACEMENT.items():
        for f in (again / "robots").glob(f"{robot}.*"):
            f.unlink()
        for f in (tmp / "mh" / f"host-{h}" / "robots").glob(f"{robot}.*"):
            shutil.copy2(f, again / "robots" / f.name)
    (again / "fleet.mcap").rename(again / "fleet.mcap.partial")
    merged = run_fleet("merge", str(again))
    assert merged.returncode == 0, merged.stderr[-2000:]
    assert _messages(again / "fleet.mcap") == _messages(out / "fleet.mcap")
    redo = json.loads((again / "results.json").read_text())
    assert redo["status"] == "ok" and redo["ledger"]["total_bytes"] == led["total_bytes"]
    print(f"\nwall time: one box {WALL['one box']:.1f} s (its run {ref['wall_seconds']:.1f} s);"
          f" three hosts {WALL['three hosts']:.1f} s = services up and seen from A after "
          f"{WALL['services']:.1f} s, then fleet up --connect (its run "
          f"{res['wall_seconds']:.1f} s)")


def test_a_cut_link_fails_one_encounter_and_the_healed_link_serves_the_next(hosts, mesh):
    tmp = mesh["tmp"]
    run = "cut-" + secrets.token_hex(4)
    sc = tmp / "cut.toml"
    sc.write_text(replace_exactly(mesh["scenario"].read_text(), "query_s = 60", "query_s = 4"))
    folder = tmp / "cut"
    folder.mkdir()
    t0 = time.monotonic()
    serve_robots(hosts, mesh, sc, run, folder, PLACEMENT, "teacher")
    iface = hosts.links[frozenset(("a", "c"))].ends["a"]
    sup = hosts.run("a", [sys.executable, str(SUPERVISOR),
                          str(sc), str(folder / "run"), run, mesh["hub_a"], mesh["ca"], iface,
                          "2", "3", "teacher3"], env=mesh["env"], timeout=400)
    WALL["cut and heal"] = time.monotonic() - t0
    assert sup.returncode == 0, sup.stderr[-3000:]
    assert "cut " in sup.stderr and "healed " in sup.stderr
    res = json.loads((folder / "run" / "results.json").read_text())
    assert res["status"] == "ok"
    s = {r["stage"]: r for r in res["stages"]}
    # Stage 2: teacher2 is behind the cut: no reply within the 4 s query timeout, the
    # student keeps its model, the run goes on.
    assert re.match(r"BusUnavailable: .*teacher2/\w+ within 4 s", s[2]["outcome"]), s[2]
    assert s[2]["pseudo_samples"] == 0 and s[2]["accuracy"] == s[1]["accuracy"]
    enc = {e["stage"]: e for e in res["encounters"]}
    assert enc[2]["outcome"] == s[2]["outcome"]
    # Stage 3: teacher3 is on C too; the link is back.
    assert s[3]["outcome"] == "ok" and s[3]["pseudo_samples"] > 0
    assert s[1]["outcome"] == "ok" and s[1]["pseudo_samples"] > 0
    led = res["ledger"]
    assert res["mcap"]["messages"] == led["total_messages"]  # the ledger equals fleet.mcap
    assert res["mcap"]["bytes"] == led["total_bytes"]
    # What the cut swallowed (the unanswered request, or teacher2's late answer to it) is the
    # only gap between what was sent and what was received.
    assert 1 <= led["total_messages"] - led["received_messages"] - led["lost_messages"] <= 2
    print(f"\nwall time: cut and heal on three hosts {WALL['cut and heal']:.1f} s (its run "
          f"{res['wall_seconds']:.1f} s)")
