"""The studies' engine on an in-process Dask cluster: results come back and are written by the
client, failures carry their log tail and are not retried, done runs are skipped, the outcomes
keep the plan's order, a cancelled plan stops its processes, and workers are compared."""

from __future__ import annotations

import asyncio
import json
import sys
import threading
import time
from pathlib import Path

import pytest
from distributed import LocalCluster

from studies import engine


@pytest.fixture(scope="module")
def scheduler():
    # In-process (inproc:// transport, no socket): the workers are threads of this process.
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address="127.0.0.1:0") as cluster:
        yield cluster.scheduler_address


def echo(ctx: engine.RunContext, text: str, delay: float, counter: str) -> dict[str, bytes]:
    """A run: a real process writes `text` into the scratch directory after `delay` s."""
    with open(counter, "a") as fh:
        fh.write(f"{ctx.scratch}\n")
    ctx.run([sys.executable, "-c", f"import time; time.sleep({delay}); "
             f"open('out.txt', 'w').write({text!r})"], "echo.log")
    ctx.record["text"] = text
    return {"out.txt": (ctx.scratch / "out.txt").read_bytes(), "sub/copy.txt": b"x"}


def crash(ctx: engine.RunContext, counter: str) -> dict[str, bytes]:
    with open(counter, "a") as fh:
        fh.write("ran\n")
    ctx.run([sys.executable, "-c", "import sys; print('the scenario is bad: line 3'); "
             "sys.exit(3)"], "crash.log")
    return {}


def test_results_come_back_in_plan_order_and_a_second_plan_skips_them(scheduler,
                                                                      tmp_path) -> None:
    counter = tmp_path / "count"
    # The first run is the slowest: it finishes last, and is still first in the outcomes.
    tasks = [engine.Task(f"r{i}", echo, (f"run {i}", 1.5 if i == 0 else 0.1, str(counter)),
                         tmp_path / "out" / f"r{i}") for i in range(3)]
    got = engine.run_plan(tasks, scheduler=scheduler, title="t")
    assert [o.name for o in got] == ["r0", "r1", "r2"]
    assert [o.status for o in got] == ["ok"] * 3
    for i in range(3):
        d = tmp_path / "out" / f"r{i}"
        assert (d / "out.txt").read_text() == f"run {i}"
        assert (d / "sub" / "copy.txt").read_bytes() == b"x"
        assert json.loads((d / engine.RECORD).read_text())["text"] == f"run {i}"
    scratches = [Path(p) for p in counter.read_text().split()]
    assert len(scratches) == 3 and not any(p.exists() for p in scratches)  # nothing left
    again = engine.run_plan(tasks, scheduler=scheduler, title="t")
    assert [o.status for o in again] == ["skipped"] * 3
    assert len(counter.read_text().split()) == 3  # nothing ran again


def test_a_run_that_fails_by_itself_is_reported_with_its_log_tail_once(scheduler,
                                                                       tmp_path) -> None:
    counter = tmp_path / "count"
    tasks = [engine.Task("bad", crash, (str(counter),), tmp_path / "out" / "bad"),
             engine.Task("good", echo, ("fine", 0.1, str(tmp_path / "c2")),
                         tmp_path / "out" / "good")]
    bad, good = engine.run_plan(tasks, scheduler=scheduler, title="t")
    assert bad.status == "failed" and "exited 3" in bad.error
    assert "the scenario is bad: line 3" in bad.log_tail
    assert good.status == "ok"
    assert counter.read_text() == "ran\n"  # not retried
    assert not (tmp_path / "out" / "bad").exists()  # nothing written for it
    lines = engine.summary_lines([bad, good])
    assert lines[0].startswith("bad: failed:") and "the scenario is bad" in "\n".join(lines)
    assert lines[-1] == "1 ok, 0 skipped, 1 failed, 0 cancelled"


def test_returned_files_stay_in_their_folder_and_unfinished_ones_are_kept(tmp_path) -> None:
    dest = tmp_path / "run"
    with pytest.raises(engine.EngineError, match="escapes its run folder"):
        engine.write_files(dest, {"../evil.txt": b"x"}, {})
    assert not (tmp_path / "evil.txt").exists() and not dest.exists()
    assert not list(tmp_path.iterdir())  # no partial folder either
    dest.mkdir()
    (dest / "robots.log").write_text("what an unfinished run left")
    engine.write_files(dest, {"results.csv": b"a,b\n"}, {"wall_seconds": 1.0})
    assert (dest / "results.csv").read_bytes() == b"a,b\n"
    moved = [p for p in tmp_path.iterdir() if p.name.startswith("run.replaced-")]
    assert len(moved) == 1 and (moved[0] / "robots.log").exists()


def test_cancelling_a_plan_stops_its_processes(tmp_path) -> None:
    ctx = engine.RunContext(tmp_path, "plan-x")
    errors: list[BaseException] = []

    def run() -> None:
        try:
            ctx.run([sys.executable, "-c", "import time; print('up', flush=True); "
                     "time.sleep(120)"], "sleep.log")
        except BaseException as e:  # noqa: BLE001 - the test reads it
            errors.append(e)

    t = threading.Thread(target=run)
    t.start()
    deadline = time.monotonic() + 30
    while "up" not in engine.tail(tmp_path / "sleep.log") and time.monotonic() < deadline:
        time.sleep(0.05)
    t0 = time.monotonic()
    pids = asyncio.run(engine.stop_plan("plan-x", grace_s=10))
    t.join(timeout=15)
    assert not t.is_alive() and len(pids) == 1
    assert time.monotonic() - t0 < 10  # SIGTERM sufficed
    assert isinstance(errors[0], engine.Cancelled)
    assert not Path(f"/proc/{pids[0]}").exists()
    with pytest.raises(engine.Cancelled):  # no later run of the plan starts on this worker
        ctx.run([sys.executable, "-c", "pass"], "late.log")


def test_workers_are_compared_with_the_client(scheduler) -> None:
    from distributed import Client

    sw = engine.software()
    assert sw["ccl-fleet"] != "not installed" and len(sw["sources"]) == 16
    assert all(p.startswith(engine.PLUGIN_GROUP_PREFIX) for p in sw["plugins"])
    with Client(scheduler) as client:
        theirs = engine.check_workers(client)
    assert len(theirs) == 2 and all(v == sw for v in theirs.values())


def test_software_differences_name_what_differs() -> None:
    here = engine.software()
    assert engine.software_differences(here, dict(here)) == []
    other_torch = dict(here, torch="2.0.0")
    assert engine.software_differences(here, other_torch) == [
        f"torch '2.0.0' (client: {here['torch']!r})"]
    # The client's own checkout (same boot, same folders): the same files, whatever a digest
    # taken a moment later says; another checkout is compared by content.
    edited = dict(here, sources="0" * 16)
    assert engine.software_differences(here, edited) == []
    elsewhere = dict(edited, checkout="another-machine:/src")
    assert engine.software_differences(here, elsewhere) == [
        f"sources '{'0' * 16}' (client: {here['sources']!r})"]
    plugin = dict(here, plugins=["ccl_fleet.strategies:margin=fleet-margin 0.1.0"])
    assert "ccl_fleet.strategies:margin" in engine.software_differences(here, plugin)[0]


def test_two_runs_of_one_plan_cannot_share_a_name(tmp_path) -> None:
    t = engine.Task("a", crash, ("x",), tmp_path / "a")
    with pytest.raises(engine.EngineError, match="share a name"):
        engine.run_plan([t, t])


def test_the_command_line_call_says_why_a_plan_did_not_run(scheduler, tmp_path,
                                                           capsys) -> None:
    """run_plan_cli: a plan that cannot run is exit 2 with the reason under the command's
    name; Ctrl-C (here raised where the client handles an outcome) is exit 130 after the
    engine cancelled the plan, the finished run kept."""
    t = engine.Task("a", crash, (str(tmp_path / "n"),), tmp_path / "a")
    assert engine.run_plan_cli([t, t], prog="my-study", scheduler=None, jobs=1,
                               title="t") == 2
    assert "my-study: t: two runs of one plan share a name" in capsys.readouterr().err

    def interrupt(task: engine.Task, outcome: engine.Outcome) -> None:
        raise KeyboardInterrupt

    tasks = [engine.Task("fast", echo, ("one", 0.0, str(tmp_path / "c")), tmp_path / "fast")]
    assert engine.run_plan_cli(tasks, prog="my-study", scheduler=scheduler, jobs=1,
                               title="t", on_outcome=interrupt) == 130
    err = capsys.readouterr().err
    assert "my-study: interrupted; the finished runs are kept" in err
    assert (tmp_path / "fast" / "out.txt").read_text() == "one"
