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


def _hub(env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    """`fleet hub` on a free loopback port, once it listens; the process and its endpoint."""
    hub = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(["fleet", "hub", "--listen", hub], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert hub in proc.stdout.readline()
    return proc, hub


# `fleet` in the tutorial's venv (the plugins installed), and in the project's environment.
VENV_FLEET, OWN_FLEET = ["fleet"], [sys.executable, "-m", "fleet.cli.main"]


def _robot(fleet: list[str], sc: Path, robot: str, run: str, hub: str, out: Path,
           env: dict[str, str], err: Path) -> subprocess.Popen:
    """`fleet robot SCENARIO --id ROBOT ... --connect HUB`, as an operator starts one."""
    return subprocess.Popen([*fleet, "robot", str(sc), "--id", robot, "--run", run,
                             "--connect", hub, "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=err.open("w"))


def _token(s, run: str, robot: str, proc: subprocess.Popen, err: Path,
           endpoint: str = "alive") -> None:
    """Until `robot`'s liveliness token (`alive`, or `starting` while it prepares) is up."""
    deadline = time.monotonic() + 240
    while not [r for r in s.liveliness().get(f"fleet/{run}/{robot}/{endpoint}", timeout=2)
               if r.ok is not None]:
        assert proc.poll() is None, err.read_text()[-2000:]
        assert time.monotonic() < deadline, f"{robot} never declared its {endpoint} token"
        time.sleep(0.1)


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
    sc = tmp_path / "svc.toml"
    sc.write_text(SERVICE)
    procs: list[subprocess.Popen] = []
    try:
        hub_proc, hub = _hub(env)
        procs.append(hub_proc)
        err = tmp_path / "t1.err"
        teacher = _robot(OWN_FLEET, sc, "teacher1", run, hub, tmp_path / "t1", mine, err)
        procs.append(teacher)
        s = client(hub, credential("outsider", mine))
        try:
            _token(s, run, "teacher1", teacher, err)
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
        # Refused before anything started: the student (first of the plan) was not spawned.
        res = json.loads((tmp_path / "up/results.json").read_text())
        assert res["robots"] == [] and res["stages"] == [], res
        assert "nothing was started" in res["failures"][0]["error"]
        assert not list((tmp_path / "up/robots").glob("student.*"))
        down = subprocess.run(["fleet", "down", "--connect", hub, "--run", run], env=env,
                              capture_output=True, text=True, timeout=120)
        assert down.returncode == 0, down.stderr
        assert teacher.wait(timeout=60) == 0
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        kill_leftovers(procs)


def test_a_teacher_replaced_without_the_plugin_refuses_and_the_run_reports_it(
        tutorial, venv, tmp_path) -> None:
    """`fleet up --connect` checks every robot on the hub before it starts one; a teacher
    replaced after that check (here while the check waits for teacher2, which is preparing)
    by one without the plugin answers `unknown_program`: the encounter fails cleanly, the run
    goes on to teacher2, files the refusal naming strategy and teacher, and exits 1."""
    secret = "plugins-" + secrets.token_hex(8)
    env = {**venv, "FLEET_SECRET": secret}  # the tutorial's venv: margin installed
    mine = {**os.environ, "FLEET_SECRET": secret}  # the project's env: no tutorial package
    run = "swap-" + secrets.token_hex(4)
    sc = tmp_path / "swap.toml"
    sc.write_text(SERVICE.replace("teachers = 1", "teachers = 2"))
    procs: list[subprocess.Popen] = []
    try:
        hub_proc, hub = _hub(env)
        procs.append(hub_proc)
        errs = {r: tmp_path / f"{r}.err" for r in ("teacher1", "teacher2", "teacher1-again")}
        s = client(hub, credential("outsider", mine))
        try:
            first = _robot(VENV_FLEET, sc, "teacher1", run, hub, tmp_path / "t1", env,
                           errs["teacher1"])
            procs.append(first)
            _token(s, run, "teacher1", first, errs["teacher1"])
            second = _robot(VENV_FLEET, sc, "teacher2", run, hub, tmp_path / "t2", env,
                            errs["teacher2"])
            procs.append(second)
            _token(s, run, "teacher2", second, errs["teacher2"], "starting")
            second.send_signal(signal.SIGSTOP)  # held while it prepares: fleet up waits for it
            up_err = tmp_path / "up.err"
            up = subprocess.Popen(["fleet", "up", str(sc), "--connect", hub, "--run", run,
                                   "--out", str(tmp_path / "up")], env=env, text=True,
                                  stdout=subprocess.DEVNULL, stderr=up_err.open("w"))
            procs.append(up)
            deadline = time.monotonic() + 120
            while "teacher2 is preparing on the hub" not in up_err.read_text():
                assert up.poll() is None, up_err.read_text()[-3000:]
                assert time.monotonic() < deadline, "fleet up never waited for teacher2"
                time.sleep(0.1)
            # teacher1 passed the check; its operator now restarts it where margin is missing.
            first.send_signal(signal.SIGTERM)
            assert first.wait(timeout=60) == 143  # terminated, its logs finished
            again = _robot(OWN_FLEET, sc, "teacher1", run, hub, tmp_path / "t1b", mine,
                           errs["teacher1-again"])
            procs.append(again)
            _token(s, run, "teacher1", again, errs["teacher1-again"])
            assert "no plugin here for strategy margin" in errs["teacher1-again"].read_text()
            second.send_signal(signal.SIGCONT)
        finally:
            s.close()
        assert up.wait(timeout=600) == 1, up_err.read_text()[-3000:]
        res = json.loads((tmp_path / "up/results.json").read_text())
        met = {r["stage"]: r for r in res["stages"]}
        assert met[1]["teacher"] == "teacher1" and met[1]["strategy"] == "margin"
        assert met[1]["outcome"].startswith("unknown_program: teacher1/program: unknown "
                                            "strategy 'margin'"), met[1]
        assert met[1]["pseudo_samples"] == 0
        assert met[2]["outcome"] == "ok" and met[2]["pseudo_samples"] > 0  # the run went on
        assert res["status"] == "failed"
        assert [(f["robot"], f["stage"]) for f in res["failures"]] == [("teacher1", 1)]
        said = " ".join(up_err.read_text().split())  # the terminal's lines, unwrapped
        assert "failure: teacher1: unknown_program: teacher1/program: unknown strategy " \
               "'margin'" in said, said[-3000:]
        assert again.wait(timeout=60) == 0 and second.wait(timeout=60) == 0  # shut down
        hub_proc.send_signal(signal.SIGINT)
        assert hub_proc.wait(timeout=30) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
        kill_leftovers(procs)


@pytest.fixture(scope="module")
def broken(tutorial, venv) -> dict[str, str]:
    """The tutorial's venv with tests/helpers/broken_plugins installed too; its environment."""
    pip = subprocess.run(["python", "-m", "pip", "install", "-q",
                          str(ROOT / "tests/helpers/broken_plugins")], env=venv,
                         capture_output=True, text=True, timeout=600)
    assert pip.returncode == 0, pip.stderr[-2000:]
    return venv


def _failed_run(env: dict[str, str], tmp_path: Path, scenario: str) -> tuple[dict, str]:
    """`fleet up --quiet` of `scenario`, which must fail (exit 1): results.json, what it said."""
    sc = tmp_path / "sc.toml"
    sc.write_text(scenario)
    up = subprocess.run(["fleet", "up", str(sc), "--out", str(tmp_path / "run"), "--quiet"],
                        env=env, capture_output=True, text=True, timeout=600)
    assert up.returncode == 1, up.stderr[-3000:]
    return json.loads((tmp_path / "run/results.json").read_text()), up.stdout + up.stderr


BROKEN = """
name = "broken"
seed = 0
[ccl]
teachers = 1
[sweep]
strategies = ["raises", "too-many", "wrong-shape", "hangs", "rr"]
n = [2]
scenarios = [0]
upper_bound = false
[learning]
hidden = 64
[timeouts]
query_s = 10
"""


def test_strategies_failing_in_the_teacher_are_contained(broken, tmp_path) -> None:
    res, said = _failed_run(broken, tmp_path, BROKEN)
    met = {s["strategy"]: s for s in res["stages"] if s["stage"] == 1}
    label = "(fleet-broken-plugins 0.0.1)"
    assert met["raises"]["outcome"].startswith("program_failed: j0-teacher1/program: "
                                               f"strategy raises {label} raised "
                                               "ZeroDivisionError")
    assert "answered 40 rows; at most" in met["too-many"]["outcome"]
    assert "answered a ndarray, not a PseudoSet" in met["wrong-shape"]["outcome"]
    # The teacher's deadline (half of query_s), within the student's own wait for the answer.
    assert met["hangs"]["outcome"].startswith("program_failed: j0-teacher1/program: strategy "
                                              f"hangs {label} timed out: no answer within "
                                              "5 s"), met["hangs"]["outcome"]
    assert met["rr"]["outcome"] == "ok" and met["rr"]["pseudo_samples"] > 0  # still serving
    assert [f["robot"] for f in res["failures"]] == ["j0-teacher1"] * 4
    assert all(label in f["error"] for f in res["failures"])
    robots = {r["id"]: r["exit_code"] for r in res["robots"]}
    assert robots["j0-teacher1"] == 0  # it served to the end and shut down in order
    led = res["ledger"]
    assert (res["mcap"]["messages"], res["mcap"]["bytes"]) == (led["total_messages"],
                                                              led["total_bytes"])
    assert "strategy raises" in said and "strategy hangs" in said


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


def test_a_policy_choosing_out_of_range_stops_its_robot_named(broken, tmp_path) -> None:
    """A policy decides for its own robot: what it gets wrong stops that robot, named."""
    res, _ = _failed_run(broken, tmp_path, WANDER)
    assert res["status"] == "failed" and res["failures"]
    why = ("policy wanders (fleet-broken-plugins 0.0.1) chose 'r99', not one of the robots "
           "in range it may ask")
    assert all(why in f["stderr_tail"] for f in res["failures"])
