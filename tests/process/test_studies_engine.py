"""The studies' engine end to end: the smoke plan of the CCL science run on an embedded local
cluster, on an external `dask scheduler` + two `dask worker`s that cannot see the client's --out,
and with one of those workers killed (-9, its process group) in the middle of the plan."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.helpers.paths import ROOT

# Each plan takes about 2 min on this machine alone; the timeouts leave room for a shared one.
pytestmark = [pytest.mark.process, pytest.mark.timeout(1800)]

SMOKE = ["default-rrf-100-s0-smoke", "default-rrf-100-s1-smoke", "default-rrf-100-s2-smoke",
         "default-rrf-100-s3-smoke"]
# Each worker in its own mount namespace with an empty tmpfs over the client's --out: it
# cannot see (or write) the client's results; everything comes back through the engine.
HIDE_OUT = 'mount -t tmpfs tmpfs "$0" && exec "$@"'


def science(out: Path, *extra: str, env: dict[str, str] | None = None,
            timeout: float = 1200) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "studies.ccl.science", "--out", str(out),
                           "--plan", "smoke", *extra], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv") as fh:
        return list(csv.DictReader(fh))


def fleet_processes(marker: str) -> list[tuple[int, str]]:
    """Live robots and fleet supervisors whose command line names `marker` (a folder of this
    test: the workers' scratch directories are under it)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if state != "Z" and marker in cmd and ("agents.run" in cmd or "fleet.cli.main" in cmd):
            found.append((int(d.name), cmd))
    return found


def wait_no_fleet(marker: str, timeout: float = 30) -> list[tuple[int, str]]:
    deadline = time.monotonic() + timeout
    left = fleet_processes(marker)
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = fleet_processes(marker)
    return left


@pytest.fixture(scope="module")
def embedded(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """The smoke plan on the default engine: an embedded LocalCluster of two workers."""
    tmp = tmp_path_factory.mktemp("embedded")
    out = tmp / "out"
    res = science(out, "--jobs", "2", env={"DASK_TEMPORARY_DIRECTORY": str(tmp / "dask")})
    assert res.returncode == 0, res.stderr[-4000:]
    return out, res


def test_smoke_plan_on_a_two_worker_local_cluster(embedded) -> None:
    out, res = embedded
    assert "local cluster of 2 worker processes" in res.stderr
    got = rows(out)
    assert {(r["seed"], r["strategy"], r["stage"]) for r in got} == {
        (str(s), st, str(g)) for s in range(4) for st in ("rr", "entropy") for g in range(2)}
    assert all(0.0 <= float(r["accuracy"]) <= 1.0 for r in got)
    for name in SMOKE:  # what the reports read came back; the robots' MCAPs did not
        run = out / "sweep-runs" / name
        assert sorted(p.name for p in run.iterdir()) == sorted(
            ["engine.json", "levels.json", "results.csv", "results.json", "scenario.toml",
             "stage_refs.json"])
        rec = json.loads((run / "engine.json").read_text())
        assert rec["wall_seconds"] > 0 and rec["refs_seconds"] > 0
    # The workers left nothing in their scratch directories.
    assert not list((out.parent / "dask").rglob("run-*"))
    summary = json.loads((out / "results.json").read_text())
    assert [r["status"] for r in summary["runs"]] == ["ok"] * 4
    # The same command again skips every run and writes the same rows.
    again = science(out, "--jobs", "2")
    assert again.returncode == 0, again.stderr[-3000:]
    assert "every one of 4 runs is already done" in again.stderr
    assert rows(out) == got


@contextmanager
def dask_cluster(tmp: Path, out: Path, workers: int = 2,
                 env: dict[str, str] | None = None) -> Iterator[tuple[str, list, list[Path]]]:
    """`dask scheduler` and `workers` x `dask worker` on 127.0.0.1 (their HTTP servers too:
    Dask binds those to every interface unless told), each worker in its own mount namespace
    with `out` hidden, its own process group; (address, procs, local dirs)."""
    sched_file = tmp / "scheduler.json"
    logs = tmp / "logs"
    logs.mkdir(exist_ok=True)
    base_env = {**os.environ, "PYTHONPATH": str(ROOT),
                "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0", **(env or {})}
    procs: list[subprocess.Popen[bytes]] = []
    with open(logs / "scheduler.log", "wb") as fh:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", "0", "--dashboard-address", "127.0.0.1:0",
             "--scheduler-file", str(sched_file)],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, env=base_env))
    dirs = []
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:"), address
        for i in range(workers):
            d = tmp / f"worker{i}"
            d.mkdir()
            dirs.append(d)
            with open(logs / f"worker{i}.log", "wb") as fh:
                procs.append(subprocess.Popen(
                    ["unshare", "-m", "--propagation", "private", "sh", "-c", HIDE_OUT,
                     str(out), sys.executable, "-m", "distributed.cli.dask_worker", address,
                     "--host", "127.0.0.1", "--nthreads", "1", "--nworkers", "1",
                     "--dashboard-address", "127.0.0.1:0", "--memory-limit", "0",
                     "--name", f"w{i}",
                     "--local-directory", str(d)],
                    stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, cwd=d,
                    env=base_env))
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(workers, timeout=120)
            seen = client.run(os.listdir, str(out))
        # The client sees its --out; no worker does (an empty tmpfs of its own).
        assert os.listdir(out) == ["marker"]
        assert list(seen.values()) == [[]] * workers, seen
        yield address, procs, dirs
    finally:
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="hiding --out from each worker "
                                "needs a mount namespace of its own (unshare -m), i.e. root")


def _hidden_out(tmp: Path) -> Path:
    out = tmp / "out"
    out.mkdir()
    (out / "marker").write_text("the client's --out\n")
    return out


@needs_root
def test_external_cluster_that_cannot_see_out_writes_the_same_rows(embedded, tmp_path) -> None:
    out = _hidden_out(tmp_path)
    with dask_cluster(tmp_path, out) as (address, _, dirs):
        res = science(out, "--scheduler", address)
        assert res.returncode == 0, res.stderr[-4000:]
        assert f"on {address}" in res.stderr
        assert rows(out) == rows(embedded[0])
        ran = {json.loads((out / "sweep-runs" / n / "engine.json").read_text())["worker_pid"]
               for n in SMOKE}
        assert len(ran) == 2  # both workers ran runs
        for d in dirs:  # and left nothing in their scratch directories
            assert not list(d.rglob("run-*")), list(d.rglob("run-*"))
    assert not fleet_processes(str(tmp_path))


@needs_root
def test_a_worker_killed_mid_plan_loses_no_row_and_leaves_no_robot(embedded, tmp_path) -> None:
    out = _hidden_out(tmp_path)
    with dask_cluster(tmp_path, out) as (address, procs, dirs):
        client = subprocess.Popen([sys.executable, "-m", "studies.ccl.science", "--out",
                                   str(out), "--plan", "smoke", "--scheduler", address],
                                  cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True)
        victim, victim_dir = procs[1], dirs[0]  # procs[0] is the scheduler
        deadline, killed = time.monotonic() + 1200, []
        while time.monotonic() < deadline and client.poll() is None:
            done = [p for p in (out / "sweep-runs").glob("*-smoke") if p.is_dir()]
            robots = [p for p, cmd in fleet_processes(str(victim_dir)) if "agents.run" in cmd]
            if done and robots:  # a run finished, and the victim is in the middle of one
                os.killpg(victim.pid, signal.SIGKILL)
                killed = robots
                break
            time.sleep(0.3)
        assert killed, "worker 0 never ran a fleet while the plan ran"
        stdout, stderr = client.communicate(timeout=1200)
        assert client.returncode == 0, stderr[-4000:]
        assert rows(out) == rows(embedded[0])
        left = wait_no_fleet(str(victim_dir))
        assert not left, f"robots of the killed worker still running: {left}"
    assert not wait_no_fleet(str(tmp_path))


@needs_root
def test_a_worker_with_other_plugins_is_refused_by_name(tmp_path) -> None:
    # An installed plugin the client does not have: a distribution's metadata on the worker's
    # path declaring an entry point in a ccl_fleet.* group.
    site = tmp_path / "site"
    info = site / "fleet_margin-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fleet-margin\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[ccl_fleet.strategies]\nmargin = fleet_margin:M\n")
    out = _hidden_out(tmp_path)
    with dask_cluster(tmp_path, out, workers=1,
                      env={"PYTHONPATH": f"{ROOT}{os.pathsep}{site}"}) as (address, _, _):
        res = science(out, "--scheduler", address, timeout=120)
    assert res.returncode == 2, res.stderr[-3000:]
    assert "workers with other software than the client" in res.stderr
    assert "ccl_fleet.strategies:margin=fleet-margin 0.1.0" in res.stderr
    assert "worker tcp://127.0.0.1:" in res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["marker", "sweep-runs"]
    assert not [p for p in (out / "sweep-runs").iterdir() if p.name != "driver.json"]


def test_ctrl_c_cancels_the_plan_and_leaves_no_fleet(tmp_path) -> None:
    # SIGINT to the client alone (its own session): the client must stop the fleets on the
    # workers itself, as it must on a cluster whose workers no terminal signal reaches.
    env = {**os.environ, "DASK_TEMPORARY_DIRECTORY": str(tmp_path / "dask")}
    client = subprocess.Popen([sys.executable, "-m", "studies.ccl.science", "--out",
                               str(tmp_path / "out"), "--plan", "smoke", "--jobs", "2"],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env, start_new_session=True)
    deadline = time.monotonic() + 300
    # a fleet's supervisor (or a robot) of a run of the plan: it is running now. (Waiting for
    # a robot only could miss every one at a load of 20 and interrupt a finished plan.)
    while time.monotonic() < deadline and client.poll() is None:
        if fleet_processes(str(tmp_path)):
            break
        time.sleep(0.2)
    assert fleet_processes(str(tmp_path)), "no fleet started"
    assert client.poll() is None, "the plan ended before the test could interrupt it"
    client.send_signal(signal.SIGINT)
    _, stderr = client.communicate(timeout=120)
    assert client.returncode == 130, stderr[-3000:]
    assert "interrupted; cancelling the plan" in stderr
    assert not wait_no_fleet(str(tmp_path), timeout=10)
    unfinished = [p for p in (tmp_path / "out" / "sweep-runs").iterdir()
                  if p.is_dir() and not (p / "engine.json").exists()]
    assert not unfinished  # nothing half written
