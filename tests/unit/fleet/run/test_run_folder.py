"""A run folder holds one run: never reused without --force (which moves, never deletes), never
shared by two fleets at once (issue 12, findings 1, 2 and 10)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from fleet import scenario as sc
from fleet.cli import main as cli
from fleet.run import folder as run_folder
from fleet.run import lifecycle as run


@pytest.fixture(autouse=True)
def _nothing_starts(monkeypatch):
    def started(self):
        raise AssertionError("a fleet was started")

    monkeypatch.setattr(run.FleetRun, "_execute", started)


def test_a_used_folder_is_refused_and_left_as_it_was(tmp_path, capsys):
    out = tmp_path / "run"
    (out / "robots").mkdir(parents=True)
    old = {"results.json": b'{"status": "ok"}', "fleet.mcap": b"old run",
           "robots/teacher2.mcap": b"old teacher", "robots/aggregator.total.msgpack": b"W"}
    for name, data in old.items():
        (out / name).write_bytes(data)
    toml = tmp_path / "s.toml"
    toml.write_text(sc.default_text())
    assert cli.main(["up", str(toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err and "run folder:" not in err
    assert {n: (out / n).read_bytes() for n in old} == old


def test_force_moves_the_old_run_aside_and_deletes_nothing(tmp_path):
    out = tmp_path / "run"
    (out / "robots").mkdir(parents=True)
    (out / "results.json").write_text("old")
    (out / "robots" / "teacher2.mcap").write_text("old teacher")
    folder = run_folder.claim(out, force=True)
    try:
        assert folder.moved_to is not None and folder.moved_to.parent == tmp_path
        assert folder.moved_to.name.startswith("run.replaced-")
        assert (folder.moved_to / "results.json").read_text() == "old"
        assert (folder.moved_to / "robots" / "teacher2.mcap").read_text() == "old teacher"
        assert sorted(os.listdir(out)) == [run_folder.LOCK]
    finally:
        folder.release()


def test_two_runs_cannot_hold_one_folder(tmp_path):
    first = run_folder.claim(tmp_path / "run")
    try:
        with pytest.raises(run_folder.FolderError, match=rf"in use .*pid {os.getpid()}"):
            run_folder.claim(tmp_path / "run")
        with pytest.raises(run_folder.FolderError, match="in use"):
            run_folder.claim(tmp_path / "run", force=True)  # --force never steals a live run
    finally:
        first.release()
    run_folder.claim(tmp_path / "run").release()  # free again once the first has ended


HOLDER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from fleet.run import folder as run_folder
    run_folder.claim(Path(sys.argv[1]))
    print("held", flush=True)
    time.sleep(60)
""")


def test_the_lock_dies_with_its_holder_even_by_sigkill(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path / "run")],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(run_folder.FolderError, match="in use"):
            run_folder.claim(tmp_path / "run")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.monotonic() + 5
    while True:
        try:
            run_folder.claim(tmp_path / "run").release()
            break
        except run_folder.FolderError:
            assert time.monotonic() < deadline
            time.sleep(0.05)


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a read-only tmpfs needs root")
def test_a_read_only_folder_is_one_line_exit_2(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(ro)]
                      ).returncode != 0:
        pytest.skip("cannot mount tmpfs here")
    try:
        toml = tmp_path / "s.toml"
        toml.write_text(sc.default_text())
        for out in (ro, ro / "run"):
            assert cli.main(["up", str(toml), "--out", str(out)]) == 2
            err = capsys.readouterr().err
            assert "Read-only file system" in err and "Traceback" not in err
            assert len(err.strip().splitlines()) == 1
    finally:
        subprocess.run(["umount", str(ro)], check=True)


def test_default_folders_never_collide(tmp_path):
    base = tmp_path / "runs" / "x-20261215-010203"
    base.mkdir(parents=True)
    assert run_folder.unique_default(base) == base.with_name("x-20261215-010203-2")
