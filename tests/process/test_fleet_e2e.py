"""Real multi-process fleets on loopback: ledger equality, MCAP, Ctrl-C, a robot killed."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader

from protocol import keys
from protocol.envelope import decode
from tests.helpers.fleet_runs import (
    fleet_cmd,
    pid_alive,
    run_fleet,
    small_scenario,
    wait_robot_pids,
)

pytestmark = [pytest.mark.process, pytest.mark.timeout(300)]  # robot processes, loopback hub


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    out = tmp / "run"
    proc = run_fleet("up", str(small_scenario(tmp)), "--out", str(out), "--quiet",
                     "--rerun-save", str(tmp / "live.rrd"), env={"FLEET_SECRET": SECRET})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads((out / "results.json").read_text())


SECRET = "e2e-fleet-secret-7f3a9c"


def test_the_fleet_credential_is_never_written(finished_run):
    out, _ = finished_run
    for path in out.rglob("*"):
        if path.is_file():
            assert SECRET.encode() not in path.read_bytes(), f"credential leaked into {path}"



def test_run_has_distinct_robot_processes_and_all_stages(finished_run):
    _, res = finished_run
    assert res["status"] == "ok" and res["failures"] == []
    pids = [r["pid"] for r in res["robots"]]
    assert len(pids) == 4 and len(set(pids)) == 4
    assert [r["role"] for r in res["robots"]] == ["student", "teacher", "teacher", "teacher"]
    assert [s["stage"] for s in res["stages"]] == [0, 1, 2, 3]
    assert all(s["pseudo_samples"] > 0 for s in res["stages"][1:])
    assert all(not pid_alive(p) for p in pids)


def test_sender_receiver_and_mcap_totals_agree(finished_run):
    out, res = finished_run
    led = res["ledger"]
    assert led["total_bytes"] == led["received_bytes"] > 0
    assert led["total_messages"] == led["received_messages"] > 0
    per_robot = led["by_robot"].values()
    assert sum(r["sent_bytes"] for r in per_robot) == sum(r["received_bytes"] for r in per_robot)
    # The official reader sees exactly the ledger's messages and bytes.
    with open(out / "fleet.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary.statistics.message_count == led["total_messages"]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        count = size = 0
        topics = set()
        seqs: dict[str, list[int]] = {}
        for _schema, channel, msg in reader.iter_messages(log_time_order=True):
            assert channel.message_encoding == "msgpack"
            env, _ = decode(msg.data)
            run, robot, endpoint = keys.parse(channel.topic)
            assert run == res["run_id"] == env.run and robot in (env.src, env.dst)
            assert msg.publish_time == env.t and msg.sequence == env.seq
            seqs.setdefault(env.src, []).append(env.seq)
            topics.add(channel.topic)
            count += 1
            size += len(msg.data)
    assert (count, size) == (led["total_messages"], led["total_bytes"])
    assert all(sorted(s) == list(range(len(s))) for s in seqs.values())  # each message once
    assert len(topics) == len(summary.channels)  # one channel per key expression
    assert meta["fleet"]["seed"] == "0" and 'name = "small"' in meta["fleet"]["scenario"]
    assert meta["fleet"]["version"]
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)


def test_stage_bytes_sum_to_total(finished_run):
    _, res = finished_run
    stage_total = sum(v["bytes"] for v in res["ledger"]["by_stage"].values())
    assert stage_total == res["ledger"]["total_bytes"]


def _start(tmp, name):
    out = tmp / name
    proc = subprocess.Popen(fleet_cmd("up", str(small_scenario(tmp, name=name)), "--out",
                                      str(out), "--quiet"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return out, proc


def test_sigint_leaves_no_robot_behind(tmp_path):
    out, proc = _start(tmp_path, "sigint")
    pids = wait_robot_pids(out, 4, timeout=120)
    time.sleep(2)  # robots are busy building their worlds
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)
    elapsed = time.monotonic() - t0
    assert proc.returncode == 130
    assert elapsed < 10, f"fleet took {elapsed:.1f} s to stop"
    assert not any(pid_alive(p) for p in pids.values())
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "interrupted"


def test_killed_teacher_is_named_with_exit_code_and_log(tmp_path):
    out, proc = _start(tmp_path, "crash")
    pids = wait_robot_pids(out, 4, timeout=120)
    log = out / "robots" / "teacher2.log"
    deadline = time.monotonic() + 120
    while "ready" not in (log.read_text() if log.exists() else ""):
        assert time.monotonic() < deadline, "teacher2 never became ready"
        time.sleep(0.2)
    import os

    os.kill(pids["teacher2"], signal.SIGKILL)
    proc.communicate(timeout=240)
    assert proc.returncode == 1
    res = json.loads((out / "results.json").read_text())
    dead = [f for f in res["failures"] if f.get("robot") == "teacher2"]
    assert dead and dead[0]["exit_code"] == -9
    assert "ready" in dead[0]["stderr_tail"]
    assert not any(pid_alive(p) for p in pids.values())


def test_report_from_mcap_alone_equals_live_ledger(finished_run):
    out, res = finished_run
    proc = run_fleet("report", str(out / "fleet.mcap"), "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep["total_bytes"] == res["ledger"]["total_bytes"]
    assert rep["total_messages"] == res["ledger"]["total_messages"]
    assert rep["undecodable_messages"] == 0
    for link, row in res["ledger"]["by_link"].items():
        assert rep["by_link"][link]["bytes"] == row["bytes"]
    assert rep["total_pseudo_samples"] == sum(s["pseudo_samples"] for s in res["stages"])


@pytest.mark.parametrize("how", ["robots", "live"])
def test_replay_of_a_fresh_run_is_identical(finished_run, tmp_path, how):
    # Same machine, same seed: byte for byte (send times aside), which --exact demands, both
    # robot by robot on recorded inputs and as a live fleet re-sent the supervisor's requests.
    out, _ = finished_run
    extra = ["--live"] if how == "live" else []
    proc = run_fleet("replay", str(out / "fleet.mcap"), "--out", str(tmp_path / "replay"),
                     "--quiet", "--exact", *extra)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "IDENTICAL" in proc.stderr
    if how == "robots":
        assert "4 robots replayed one by one" in proc.stderr


def _rrd_ok(path):
    proc = subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=120)
    return proc.returncode == 0, proc.stdout + proc.stderr


def test_rerun_live_save_and_view_conversion_verify(finished_run, tmp_path):
    out, _ = finished_run
    ok, text = _rrd_ok(out.parent / "live.rrd")
    assert ok, text
    rrd = tmp_path / "view.rrd"
    proc = run_fleet("view", str(out / "fleet.mcap"), "-o", str(rrd))
    assert proc.returncode == 0, proc.stderr
    # the student and its three teachers (the supervisor is not a robot of the view)
    assert "4 stage reports" in proc.stderr and "4 robots" in proc.stderr
    ok, text = _rrd_ok(rrd)
    assert ok, text


def test_recording_explains_itself_and_the_live_view_shows_true_events(finished_run):
    from recordings import fleet_meta
    from tests.helpers.rrd import rows, texts

    out, res = finished_run
    with open(out / "fleet.mcap", "rb") as fh:
        meta = {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}
    plan, campus, outcome = fleet_meta.from_records(meta)
    assert [r.id for r in plan.robots] == [r["id"] for r in res["robots"]]
    assert [r.sessions[0] for r in plan.robots] == [r["session"] for r in res["robots"]]
    assert campus is not None and len(campus.tracks) == 4 and outcome.status == "ok"
    ents, timelines, blueprints = rows(out.parent / "live.rrd")
    assert timelines == {"bus_time", "stage"} and blueprints == 1
    ev = texts(ents["/events"])
    assert ev[0][1].startswith("plan (ccl, 4 robots)")  # the plan and campus come first
    joins = [t for _, t in ev if " joined " in t]
    assert len(joins) == 4 and all(t.endswith("liveliness token") for t in joins)
    for s in (1, 2, 3):
        assert (s, f"stage {s}: meets teacher{s}") in ev
    assert ev[-1] == (4, "run ok")  # after the shutdown stage
    assert "/campus/tracks/student0" not in ents  # static: drawn before the run, not over it
