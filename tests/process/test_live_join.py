"""A robot someone else starts (`fleet robot ... --connect`) joins a running living fleet:
`fleet hub`, then `fleet up --connect` of a scenario whose r05 joins "from outside" at 30 s of
virtual time, then `fleet robot --id r05` once the others are driving. Virtual time waits for
it there; it is adopted (never signalled), takes part from its join tick on with exactly the
encounters its trajectory gives it, and is shut down over the bus at the end."""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import time

import pytest

from fleet import scenario
from tests.helpers.fleet_runs import fleet_cmd, pid_alive
from tests.helpers.live import configs, expected_encounters, live_scenario
from tests.helpers.plain_zenoh import free_port, kill_leftovers

pytestmark = [pytest.mark.process, pytest.mark.timeout(900)]

JOIN_AT = 30

def alive_on(hub: str, run: str, env: dict[str, str]) -> set[str]:
    st = subprocess.run(fleet_cmd("status", "--connect", hub, "--json"), env=env,
                        capture_output=True, text=True, timeout=60)
    assert st.returncode == 0, st.stderr
    return {r["id"] for r in json.loads(st.stdout)["robots"] if r["run"] == run}


def test_a_robot_started_with_fleet_robot_connect_joins_the_running_simulation(tmp_path):
    env = {**os.environ, "FLEET_SECRET": "live-join-" + secrets.token_hex(8)}
    hub = f"tcp/127.0.0.1:{free_port()}"
    run = "livejoin-" + secrets.token_hex(4)
    path = live_scenario(tmp_path, "live-join", duration=150, events=(
        f'events = [{{kind = "join", robot = "r05", at_s = {JOIN_AT}, by = "outside"}}]'))
    out = tmp_path / "run"
    procs: list[subprocess.Popen] = []
    try:
        hub_proc = subprocess.Popen(fleet_cmd("hub", "--listen", hub), env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        procs.append(hub_proc)
        assert hub in hub_proc.stdout.readline()
        up = subprocess.Popen(fleet_cmd("up", str(path), "--connect", hub, "--run-id", run,
                                        "--out", str(out), "--quiet"), env=env,
                              stdout=subprocess.DEVNULL, stderr=open(tmp_path / "up.err", "w"))
        procs.append(up)
        first = {f"r0{i}" for i in range(5)}
        deadline = time.monotonic() + 400
        while not first <= alive_on(hub, run, env):  # the simulation is about to start
            assert up.poll() is None, (tmp_path / "up.err").read_text()[-3000:]
            assert time.monotonic() < deadline, "the first five robots never came up"
            time.sleep(1.0)
        assert "r05" not in alive_on(hub, run, env)
        joiner = subprocess.Popen(fleet_cmd("robot", str(path), "--id", "r05", "--run", run,
                                            "--connect", hub, "--out", str(out)), env=env,
                                  stdout=subprocess.DEVNULL,
                                  stderr=open(tmp_path / "r05.err", "w"))
        procs.append(joiner)
        assert up.wait(timeout=700) == 0, (tmp_path / "up.err").read_text()[-3000:]
        assert joiner.wait(timeout=60) == 0, (tmp_path / "r05.err").read_text()[-2000:]
        res = json.loads((out / "results.json").read_text())
        assert res["status"] == "ok" and not res["failures"]
        robots = {r["id"]: r for r in res["robots"]}
        assert robots["r05"]["adopted"] and robots["r05"]["pid"] == joiner.pid  # it execs
        assert len({r["pid"] for r in res["robots"]}) == 6
        assert [(e["kind"], e["robot"], e.get("by")) for e in res["faults"]] == [
            ("join", "r05", "outside")]
        fl = res["living"]
        by_t = {p["t"]: p for p in fl["timeline"]}
        joined = min(t for t, p in by_t.items() if "r05" in p["classes_known"])
        assert 0 < joined <= JOIN_AT // 5  # it joined the running simulation, by 30 s at last
        assert all("r05" in by_t[t]["classes_known"] for t in by_t if t >= joined)
        # exactly the encounters its trajectory gives it from its join tick on
        sc = scenario.load(path)[0]
        want = {(a, b, max(s, joined), e) for a, b, s, e in
                expected_encounters(sc.living, configs(sc.living, None)) if "r05" in (a, b)
                and e > joined}
        got = {(*e["robots"], e["start_t"], e["end_t"]) for e in fl["encounters"]
               if "r05" in e["robots"]}
        assert len(want) >= 4 and got == want  # its trajectory brings it to the others
        time.sleep(0.5)
        assert not [r for r, v in robots.items() if pid_alive(v["pid"])]
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        kill_leftovers(procs)
