"""Plugins end to end: docs/extending.md's tutorial, its commands run exactly as written in a
fresh venv where the tutorial's package is installed; a teacher on a "host" without the
plugin (the project's own environment) refuses it, is listed without it and is refused by
`fleet up --connect`; strategies that fail inside real teacher processes are contained.

The fresh venv sees the project's environment (a .pth adding its site-packages, so torch is
not downloaded again) and gets its own `fleet` command; `pip install` of a package builds it
from the registry's build backend.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import msgpack
import pytest

from recordings.mcap_io import iter_fleet
from tests.helpers.paths import ROOT
from tests.helpers.plain_zenoh import client, credential, free_port, kill_leftovers

pytestmark = [pytest.mark.process, pytest.mark.timeout(900)]

DOC = ROOT / "docs" / "extending.md"


def tutorial_commands() -> list[str]:
    """The shell lines of every ```bash block of the tutorial's section, in order."""
    section = DOC.read_text().split("## Tutorial", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.S)
    return [ln for b in blocks for ln in b.splitlines() if ln.strip() and not ln.startswith("#")]


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> dict[str, str]:
    """A fresh venv seeing the project's packages, with a `fleet` command; its environment."""
    v = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(v)], check=True,
                   timeout=120)
    py = v / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()"
                           "['purelib'])"], capture_output=True, text=True, check=True)
    here = sysconfig.get_paths()["purelib"]  # the project's environment (torch, ccl-fleet)
    Path(site.stdout.strip(), "_project_env.pth").write_text(
        f"import site; site.addsitedir({here!r})\n")
    (v / "bin" / "fleet").write_text(f"#!{py}\nimport sys\nfrom fleet.cli.main import main\n"
                                     "sys.exit(main())\n")
    (v / "bin" / "fleet").chmod(0o755)
    env = {k: x for k, x in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(PATH=f"{v / 'bin'}:{env['PATH']}", VIRTUAL_ENV=str(v))
    return env


@pytest.fixture(scope="module")
def tutorial(venv, tmp_path_factory) -> Path:
    """The tutorial's commands, as written, in a folder holding the repository's examples/."""
    work = tmp_path_factory.mktemp("tutorial")
    shutil.copytree(ROOT / "examples", work / "examples")
    commands = tutorial_commands()
    assert commands[0] == "python -m pip install ./examples/fleet-tutorial-plugins"
    assert any(c.startswith("fleet up") and "margin_sweep" in c for c in commands)
    for cmd in commands:
        done = subprocess.run(cmd, shell=True, cwd=work, env=venv, capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, f"{cmd}: exit {done.returncode}\n{done.stderr[-3000:]}"
    return work


def test_the_tutorial_runs_its_strategy_policy_and_learner(tutorial) -> None:
    sweep = json.loads((tutorial / "runs/margin-sweep/results.json").read_text())
    assert sweep["status"] == "ok" and not sweep["failures"]
    assert {s["strategy"] for s in sweep["stages"]} == {"margin", "rr", "entropy"}
    assert all(s["outcome"] == "ok" for s in sweep["stages"])
    assert sweep["plugins"] == [{"kind": "strategy", "name": "margin",
                                 "package": "fleet-tutorial-plugins", "version": "0.1.0"}]
    asked = [msgpack.unpackb(r.data, strict_map_key=False)[8]["request"]["strategy"]
             for r in iter_fleet(tutorial / "runs/margin-sweep/fleet.mcap")
             if r.topic.endswith("/program") and msgpack.unpackb(r.data)[1] == "program.query"]
    assert asked.count("margin") == 3 and asked.count("rr") == 3  # one per teacher met
    assert "| margin |" in (tutorial / "runs/margin-sweep/summary.md").read_text()
    living = json.loads((tutorial / "runs/richest-living/results.json").read_text())
    assert living["status"] == "ok"
    assert {p["name"] for p in living["plugins"]} == {"margin", "richest"}
    dsi = json.loads((tutorial / "runs/shrunk-dsi/results.json").read_text())
    assert dsi["status"] == "ok" and dsi["dsi"]["w_equal"] is True  # fleet W = pooled W
    assert dsi["dsi"]["learner"] == "shrunk-ridge"
    assert dsi["plugins"][0]["name"] == "shrunk-ridge"


def test_a_replay_without_the_plugin_names_it(tutorial, tmp_path) -> None:
    """The project's own environment has no tutorial package: its replay refuses."""
    done = subprocess.run([sys.executable, "-m", "fleet.cli.main", "replay",
                           str(tutorial / "runs/margin-sweep"), "--out", str(tmp_path / "r")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert ("needs the strategy plugin 'margin' (fleet-tutorial-plugins 0.1.0), not "
            "installed here") in done.stderr


SERVICE = """
name = "svc"
seed = 0
[ccl]
teachers = 1
strategy = "margin"
n = 2
[learning]
hidden = 64
"""


def _program(s, run: str, strategy: str) -> list:
    """A program.query to teacher1 as an outsider (docs/protocol.md's envelope)."""
    body = {"request": {"strategy": strategy, "n": 2, "seed": 1}, "x_dense": "f16",
            "p_enc": "f16", "p_k": 10}
    env = [1, "program.query", run, "my-client", "teacher1", 0, 1, time.time_ns(), body]
    replies = [r for r in s.get(f"fleet/{run}/teacher1/program", payload=msgpack.packb(env),
                                timeout=20) if r.ok is not None]
    assert len(replies) == 1
    return msgpack.unpackb(replies[0].ok.payload.to_bytes(), strict_map_key=False)


def test_a_teacher_without_the_plugin_refuses_it_and_connect_refuses_the_plan(
        tutorial, venv, tmp_path) -> None:
    secret = "plugins-" + secrets.token_hex(8)
    env = {**venv, "FLEET_SECRET": secret}
    mine = {**os.environ, "FLEET_SECRET": secret}  # the project's env: no tutorial package
    run = "svc-" + secrets.token_hex(4)
    hub = f"tcp/127.0.0.1:{free_port()}"
    sc = tmp_path / "svc.toml"
    sc.write_text(SERVICE)
    procs: list[subprocess.Popen] = []
    try:
        hub_proc = subprocess.Popen(["fleet", "hub", "--listen", hub], env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        procs.append(hub_proc)
        assert hub in hub_proc.stdout.readline()
        err = tmp_path / "t1.err"
        teacher = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli.main", "robot", str(sc), "--id", "teacher1",
             "--run", run, "--connect", hub, "--out", str(tmp_path / "t1")],
            env=mine, stdout=subprocess.DEVNULL, stderr=err.open("w"))
        procs.append(teacher)
        s = client(hub, credential("outsider", mine))
        try:
            deadline = time.monotonic() + 240
            while not [r for r in s.liveliness().get(f"fleet/{run}/teacher1/alive", timeout=2)
                       if r.ok is not None]:
                assert teacher.poll() is None, err.read_text()[-2000:]
                assert time.monotonic() < deadline, "teacher1 never declared its token"
                time.sleep(0.3)
            assert "no plugin here for strategy margin" in err.read_text()
            refused = _program(s, run, "margin")
            assert refused[1] == "error" and refused[8]["code"] == "unknown_program"
            assert "unknown strategy 'margin'" in refused[8]["detail"]
            assert _program(s, run, "rr")[1] == "program.pseudo"  # it keeps serving
        finally:
            s.close()
        st = subprocess.run(["fleet", "status", "--connect", hub, "--json"], env=env,
                            capture_output=True, text=True, timeout=60)
        assert st.returncode == 0, st.stderr
        (row,) = json.loads(st.stdout)["robots"]
        names = {x["name"]: x["version"] for x in row["strategies"]}
        assert row["id"] == "teacher1" and "margin" not in names and names["rr"]
        up = subprocess.run(["fleet", "up", str(sc), "--connect", hub, "--run", run,
                             "--out", str(tmp_path / "up"), "--quiet"], env=env,
                            capture_output=True, text=True, timeout=600)
        said = up.stdout + up.stderr
        assert up.returncode == 1, said[-3000:]
        assert "teacher1" in said and "cannot answer strategy 'margin'" in said, said[-3000:]
        down = subprocess.run(["fleet", "down", "--connect", hub, "--run", run], env=env,
                              capture_output=True, text=True, timeout=120)
        assert down.returncode == 0, down.stderr
        assert teacher.wait(timeout=60) == 0
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        kill_leftovers(procs)


BROKEN = """
name = "broken"
seed = 0
[ccl]
teachers = 1
[sweep]
strategies = ["raises", "too-many", "wrong-shape", "rr"]
n = [2]
scenarios = [0]
upper_bound = false
[learning]
hidden = 64
"""


def test_strategies_failing_in_the_teacher_are_contained(tutorial, venv, tmp_path) -> None:
    pip = subprocess.run(["python", "-m", "pip", "install", "-q",
                          str(ROOT / "tests/helpers/broken_plugins")], env=venv,
                         capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr[-2000:]
    sc = tmp_path / "broken.toml"
    sc.write_text(BROKEN)
    up = subprocess.run(["fleet", "up", str(sc), "--out", str(tmp_path / "run"), "--quiet"],
                        env=venv, capture_output=True, text=True, timeout=600)
    assert up.returncode == 1, up.stderr[-3000:]
    res = json.loads((tmp_path / "run/results.json").read_text())
    met = {s["strategy"]: s for s in res["stages"] if s["stage"] == 1}
    label = "(fleet-broken-plugins 0.0.1)"
    assert met["raises"]["outcome"].startswith("program_failed: j0-teacher1/program: "
                                               f"strategy raises {label} raised "
                                               "ZeroDivisionError")
    assert "answered 40 rows; at most" in met["too-many"]["outcome"]
    assert "answered a ndarray, not a PseudoSet" in met["wrong-shape"]["outcome"]
    assert met["rr"]["outcome"] == "ok" and met["rr"]["pseudo_samples"] > 0  # still serving
    assert [f["robot"] for f in res["failures"]] == ["j0-teacher1"] * 3
    assert all(label in f["error"] for f in res["failures"])
    robots = {r["id"]: r["exit_code"] for r in res["robots"]}
    assert robots["j0-teacher1"] == 0  # it served to the end and shut down in order
    led = res["ledger"]
    assert (res["mcap"]["messages"], res["mcap"]["bytes"]) == (led["total_messages"],
                                                              led["total_bytes"])
    assert "strategy raises" in up.stderr + up.stdout


WANDER = """
name = "wander"
seed = 0
mode = "living"
[living]
robots = 3
duration_s = 200
policy = "wanders"
strategy = "rr"
n = 3
[learning]
hidden = 64
"""


def test_a_policy_choosing_out_of_range_stops_its_robot_named(tutorial, venv, tmp_path) -> None:
    """A policy decides for its own robot: what it gets wrong stops that robot, named."""
    pip = subprocess.run(["python", "-m", "pip", "install", "-q",
                          str(ROOT / "tests/helpers/broken_plugins")], env=venv,
                         capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr[-2000:]
    sc = tmp_path / "wander.toml"
    sc.write_text(WANDER)
    up = subprocess.run(["fleet", "up", str(sc), "--out", str(tmp_path / "run"), "--quiet"],
                        env=venv, capture_output=True, text=True, timeout=600)
    assert up.returncode == 1, up.stderr[-3000:]
    res = json.loads((tmp_path / "run/results.json").read_text())
    assert res["status"] == "failed" and res["failures"]
    why = ("policy wanders (fleet-broken-plugins 0.0.1) chose 'r99', not one of the robots "
           "in range it may ask")
    assert all(why in f["stderr_tail"] for f in res["failures"])
