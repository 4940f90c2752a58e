"""The Rerun view of a recording: blueprint, timelines, true events, soft live failures."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.helpers.paths import DATA

rr = pytest.importorskip("rerun")

from fleet.view.live import open_view  # noqa: E402
from recordings import fleet_meta  # noqa: E402
from recordings import rerun_layout as L  # noqa: E402
from recordings.fleet_file import open_recording  # noqa: E402
from recordings.mcap_io import read_messages  # noqa: E402
from recordings.rerun_convert import OLD_RECORDING, add_recording, mcap_to_rrd  # noqa: E402
from recordings.rerun_view import FleetView  # noqa: E402
from recordings.rerun_viewer import viewer_executable  # noqa: E402
from tests.helpers.rrd import rows, static_paths, texts  # noqa: E402
from tests.helpers.view import GOLDEN, with_records  # noqa: E402

OLD_CCL = DATA / "ccl_small_before_plan_records.mcap"


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("view")
    mcap = with_records("ccl_small", tmp / "fleet.mcap")
    info = mcap_to_rrd(mcap, tmp / "view.rrd")
    assert "/summary/totals" in static_paths(tmp / "view.rrd")  # on every timeline
    return info, *rows(tmp / "view.rrd")


def test_only_bus_time_and_stage_and_a_blueprint(converted):
    info, ents, timelines, blueprints = converted
    assert timelines == {L.BUS_TIME, L.STAGE}  # no log_time
    assert blueprints == 1
    assert info["stages"] == 4 and info["inferred_plan"] == 0


def test_events_carry_their_own_stage(converted):
    _, ents, _, _ = converted
    ev = texts(ents["/events"])
    assert (0, "student0 joined (student, 2012-01-08): in the recorded plan") in ev
    for s in (1, 2, 3):
        meets = [t for st, t in ev if t.startswith(f"stage {s}: student0 meets teacher{s}")]
        assert len(meets) == 1
        assert (s, meets[0]) in ev  # stamped with stage s, never s - 1
        done = [st for st, t in ev if t.startswith(f"stage {s}: student0 top-1")]
        assert done == [s]
    assert ev[-1][1] == "run ok"


def test_accuracy_and_cumulative_bytes(converted):
    _, ents, _, _ = converted
    top1 = ents["/accuracy/student0/top1"]
    assert [r["stage"] for r in top1] == [0, 1, 2, 3]
    kt = [r["Scalars:scalars"][0] for r in ents["/traffic/kt/teacher1/student0"]]
    assert kt == sorted(kt) and kt[-1] > 2000  # a running total, pseudo-samples included
    allk = [r["Scalars:scalars"][0] for r in ents["/traffic/kt/all"]]
    control = [r["Scalars:scalars"][0] for r in ents["/traffic/control/all"]]
    msgs, _, _ = read_messages(GOLDEN / "ccl_small.mcap")
    assert allk[-1] + control[-1] == sum(len(m.data) for m in msgs)  # every byte, once
    assert len(ents["/fleet/links/teacher2/student0"]) == 2


def test_old_recordings_convert_with_one_line_saying_so(tmp_path):
    # Both goldens are now recorded with the plan records; a copy of ccl_small as recorded
    # before there were any (fleet metadata only) keeps the old-recording path tested.
    for old in (OLD_CCL,):
        info = mcap_to_rrd(old, tmp_path / "old.rrd")
        ents, timelines, _ = rows(tmp_path / "old.rrd")
        assert info["inferred_plan"] == 1 and timelines == {L.BUS_TIME, L.STAGE}
        ev = [t for _, t in texts(ents["/events"])]
        assert ev.count(OLD_RECORDING) == 1
        assert not any(p.startswith("/campus") for p in ents)
    info = mcap_to_rrd(GOLDEN / "dsi_small.mcap", tmp_path / "dsi_small.rrd")
    assert info["inferred_plan"] == 0
    dsi_ev = texts(rows(tmp_path / "dsi_small.rrd")[0]["/events"])
    assert (1, "stage 1: session 0 (2012-01-08) -> dsi0") in dsi_ev
    assert sum(t.startswith("stage 6: dsi") and "top-1" in t for _, t in dsi_ev) == 3


def test_dsi_view_has_node_accuracy_and_the_aggregator_total(tmp_path):
    mcap = with_records("dsi_small", tmp_path / "fleet.mcap")
    mcap_to_rrd(mcap, tmp_path / "dsi.rrd")
    ents, _, _ = rows(tmp_path / "dsi.rrd")
    totals = [r["Scalars:scalars"][0] for r in ents["/dsi/samples"]]
    # 70 frames a session; the hold-back (min_class_count = 2) keeps a class's lone sample
    # home until a later session, so the aggregator's total trails 70 k by what is held.
    assert totals == [65, 132, 200, 270, 339]
    assert {p for p in ents if p.startswith("/accuracy/")} == {
        f"/accuracy/dsi{k}/{m}" for k in range(3) for m in ("top1", "macro")}


def test_poses_and_encounters_over_virtual_time(tmp_path):
    view = FleetView("moving", save=tmp_path / "m.rrd")
    for k in range(3):
        view.log_pose("teacher1", 10.0 * k, 100.0 + k, -300.0, heading=0.5)
    view.log_encounter(20.0, "student0", "teacher1", (0, 0), (10, 5), "in range")
    view.close()
    ents, timelines, _ = rows(tmp_path / "m.rrd")
    assert L.VIRTUAL_TIME in timelines
    assert len(ents["/campus/robots/teacher1"]) == 3
    assert len(ents["/campus/encounters/student0/teacher1"]) == 1


def test_a_failing_live_view_warns_once_and_the_run_goes_on(tmp_path):
    said: list[str] = []
    view = FleetView("soft", save=tmp_path / "s.rrd", soft=True, warn=said.append)

    def broken(*a, **k):
        raise RuntimeError("gRPC has been unable to connect for 32s")

    view.rec.log = broken
    view.event("one")
    view.message(1, "supervisor", "student0", "control.evaluate", 80, 0)
    view.close()
    assert len(said) == 1 and "--rerun-save FILE" in said[0]


def test_rerun_without_a_display_is_one_warning(monkeypatch):
    for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(v, raising=False)
    said: list[str] = []
    assert open_view("r", "spawn", None, said.append) is None
    assert len(said) == 1 and "--rerun-save FILE" in said[0] and "display" in said[0]


def test_the_viewer_is_found_next_to_the_interpreter(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    exe = viewer_executable()
    assert exe == str(Path(sys.executable).parent / "rerun")


def test_sweep_reports_are_named_by_their_condition():
    from recordings.fleet_file import Envelope
    from recordings.rerun_convert import _conditions

    def env(kind, src, dst, at, **body):
        return Envelope(kind, src, dst, 0, at, 0, body)

    envs = list(enumerate([
        env("control.evaluate", "supervisor", "student0", 0, stage=0, strategy="rr"),
        env("control.stage_report", "student0", "supervisor", 0, stage=0),
        env("control.encounter", "supervisor", "student0", 1, strategy="rr", n=5),
        env("control.stage_report", "student0", "supervisor", 1, stage=1),
        env("control.evaluate", "supervisor", "student0", 0, stage=0, strategy="us"),
        env("control.stage_report", "student0", "supervisor", 0, stage=0),
        env("control.encounter", "supervisor", "student0", 1, strategy="us", n=10),
        env("control.stage_report", "student0", "supervisor", 1, stage=1),
    ]))
    assert _conditions(envs) == {1: "rr n=5", 3: "rr n=5", 5: "us n=10", 7: "us n=10"}
    assert _conditions(envs[:4]) == {}  # one condition: series named by the student alone


def test_a_live_view_of_a_living_fleet_takes_its_layout_and_virtual_time(tmp_path):
    """`fleet up --rerun` opens before the plan is known (as CCL); the living fleet's plan
    brings its blueprint, and the recorded traffic at the end lands on virtual time."""
    mcap = DATA / "view_living.mcap"
    plan, campus, _ = fleet_meta.from_records(open_recording(mcap).metadata)
    view = FleetView("live-living", save=tmp_path / "live.rrd")
    view.start(plan, campus)
    assert view.mode == "living"
    add_recording(view, mcap, live=True)
    view.outcome("ok")
    view.close()
    ents, timelines, blueprints = rows(tmp_path / "live.rrd")
    assert L.VIRTUAL_TIME in timelines and blueprints == 2  # CCL's default, then living's
    assert {f"/accuracy/r0{k}" for k in range(4)} <= set(ents)
    # only the graph's first state (logged at start, before any traffic) has no virtual time;
    # rows are compared as a set: the file's row order is not the order they were logged in
    untimed = [r for r in ents["/fleet/robots"] if r.get(L.VIRTUAL_TIME) is None]
    assert len(untimed) <= 1 and len(ents["/fleet/robots"]) > 1
    assert "/fleet/robots" in ents and not [p for p in ents if p.endswith("/everyone")
                                            and p.startswith("/fleet/")]
