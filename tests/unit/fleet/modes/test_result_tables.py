"""The terminal's results table, row by row, where the small real runs of
tests/process/test_run_tables.py do not go: a living robot killed mid-run, a DSI fleet whose W
differs, errors said as a person reads them, and the rendered text itself."""

from __future__ import annotations

from types import SimpleNamespace

from rich.console import Console

from fleet.modes.ccl.mode import stage_table
from fleet.modes.dsi.mode import DsiMode
from fleet.modes.dsi.plan import DsiPlan
from fleet.modes.living.mode import LivingMode
from fleet.view.terminal import outcome_title, plain_outcome, results_table


def _robot(rid: str, last_t: int) -> dict:
    return {"id": rid, "first_t": 0, "last_t": last_t, "top1_start": 0.2, "top1_end": 0.3,
            "macro_start": 0.1, "macro_end": 0.15, "classes_start": 10, "classes_end": 25,
            "kt_bytes": 12345}


def test_a_living_robot_that_left_says_when_and_why():
    results = {"status": "ok", "robots": [{"id": "r00", "exit_code": 0},
                                          {"id": "r01", "exit_code": -9}],
               "faults": [{"kind": "kill", "robot": "r01", "tick": 12, "at_s": 60.0}],
               "living": {"ticks": 21, "robots": [_robot("r00", 20), _robot("r01", 12)],
                          "encounters": [{"robots": ["r00", "r01"]}],
                          "exchanges": [{"student": "r00", "outcome": "learned"},
                                        {"student": "r00", "outcome": "out of range"}]}}
    rows = LivingMode().table_rows(SimpleNamespace(), results)
    assert [r["outcome"] for r in rows] == ["ok", "left at tick 12 (kill fault)"]
    assert rows[0]["exchanges learned/asked"] == "1/2" and rows[1]["encounters"] == 1
    assert rows[0]["classes known"] == "10 -> 25"


def test_a_dsi_fleet_whose_w_differs_says_so_in_every_row():
    mode = DsiMode(plan=DsiPlan(nodes=["dsi0"], aggregator="aggregator", dates=["d"],
                                assignment={0: "dsi0"}))
    mode.plan.sessions.append({"node": "dsi0"})
    mode.plan.evals["dsi0"] = {"count": 70, "accuracy": 0.5, "class_correct": {1: 1},
                               "class_total": {1: 2}, "test_samples": 2, "fetched_bytes": 9}
    mode.check_ = {"w_equal": False}
    rows = mode.table_rows(SimpleNamespace(), {"status": "failed"})
    assert rows[0]["outcome"] == "failed" and rows[0]["samples in W"] == 70
    rows = mode.table_rows(SimpleNamespace(), {"status": "ok"})
    assert rows[0]["outcome"] == "W differs from the centralised W"


def test_errors_are_said_as_a_person_reads_them():
    assert plain_outcome("ok") == plain_outcome(None) == "ok"
    assert plain_outcome("BusUnavailable: unavailable: no reply from fleet/faults-1a2b/teacher2/"
                         "program within 5 s") == ("no reply from teacher2's program endpoint "
                                                   "within 5 s")
    assert plain_outcome("ValueError: bad answer") == "bad answer"


def test_the_rendered_table_holds_the_failed_encounter_and_its_robot():
    results = {"run_id": "r1", "status": "ok",
               "faults": [{"kind": "kill", "stage": 1, "robot": "teacher1"}],
               "stages": [{"student": "student0", "stage": 0, "teacher": "", "accuracy": 0.2,
                           "macro_accuracy": 0.1, "pseudo_samples": 0, "bytes": 0,
                           "message_bytes": 0, "outcome": "ok"},
                          {"student": "student0", "stage": 1, "teacher": "teacher1",
                           "accuracy": 0.2, "macro_accuracy": 0.1, "pseudo_samples": 0,
                           "bytes": 0, "message_bytes": 40,
                           "outcome": "BusUnavailable: no reply from fleet/r1/teacher1/classes "
                                      "within 5 s"}]}
    rows = stage_table(results)
    console = Console(width=250, record=True)
    console.print(results_table(outcome_title(results, rows), rows))
    text = console.export_text()
    assert "run r1 - ok, 1 of 2 rows failed (see outcome)" in text
    line = next(ln for ln in text.splitlines() if "teacher1" in ln)
    assert "kill teacher1" in line and "no reply from teacher1's classes endpoint" in line
    assert "- (supervised)" in text and "40" in text
