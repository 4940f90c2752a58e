"""`fleet merge RUN` assembles a killed run from its robots' logs (issue 12, finding 18):
fleet.mcap, results.json with status "killed", the stages the robots reported, the gaps.
Built from the golden recordings (no processes), one robot log per sender."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agents.config import RobotConfig
from fleet import scenario as sc
from fleet.cli import main as cli
from recordings.mcap_io import McapLog, iter_fleet
from recordings.replay import envelope_src, load
from tests.helpers.paths import ROOT

GOLDEN = ROOT / "recordings" / "golden"


def _killed_run(tmp: Path, name: str, lose: str = "") -> tuple[Path, int]:
    """The run folder of a golden recording as its supervisor's SIGKILL would leave it: the
    scenario, robot configs and one MCAP log per sender; `lose` loses its log's end."""
    rec = load(GOLDEN / f"{name}.mcap")
    run = tmp / "run"
    robots = run / "robots"
    robots.mkdir(parents=True)
    (run / "scenario.toml").write_text(rec.scenario_text)
    by_src: dict[str, list] = {}
    for m in rec.messages:
        by_src.setdefault(envelope_src(m), []).append(m)
    for robot, msgs in by_src.items():
        log = McapLog(robots / f"{robot}.mcap")
        log.metadata("robot", {"id": robot, "run": rec.run_id, "pid": "12345"})
        for m in msgs:
            log.write(m.topic, m.data, log_time=m.log_time, publish_time=m.publish_time,
                      seq=m.sequence)
        log.close()
        if robot.startswith("supervisor"):
            continue
        role = ("student" if robot.startswith("student") else "teacher"
                if robot.startswith("teacher") else "aggregator" if robot == "aggregator"
                else "dsi")
        cfg = RobotConfig(run=rec.run_id, robot=robot, role=role, index=0, hub="",
                          out_dir=str(robots), seed=0, session="2012-01-08")
        (robots / f"{robot}.config.json").write_text(cfg.model_dump_json())
    if lose:
        path = robots / f"{lose}.mcap"
        path.write_bytes(path.read_bytes()[:-200])  # killed: the summary never written
    return run, len(rec.messages)


def test_merge_assembles_a_killed_ccl_run(tmp_path, capsys):
    run, total = _killed_run(tmp_path, "ccl_small", lose="teacher2")
    assert cli.main(["merge", str(run)]) == 0
    res = json.loads((run / "results.json").read_text())
    assert res["status"] == "killed" and res["assembled_by"] == "fleet merge"
    assert res["run_id"] == "golden-ccl-small"
    assert [s["stage"] for s in res["stages"]] == [0, 1, 2, 3]
    assert all(r["exit_code"] is None and r["pid"] == 12345 for r in res["robots"])
    assert any(g.startswith("teacher2: log ended early") for g in res["gaps"])
    assert any(g.startswith("student0: no ledger") for g in res["gaps"])
    assert res["mcap"]["incomplete_parts"] == ["teacher2"]
    assert sum(1 for _ in iter_fleet(run / "fleet.mcap")) == res["mcap"]["messages"] <= total
    err = capsys.readouterr().err
    assert "status killed" in err and "Traceback" not in err


def test_merge_assembles_a_killed_dsi_run(tmp_path):
    run, total = _killed_run(tmp_path, "dsi_small")
    assert cli.main(["merge", str(run)]) == 0
    res = json.loads((run / "results.json").read_text())
    assert res["status"] == "killed" and res["mcap"]["messages"] == total
    # The nodes' session reports were filed as the live run filed them.
    assert len(res["dsi"]["sessions"]) == sc.parse(
        (run / "scenario.toml").read_text()).dsi.sessions


@pytest.mark.parametrize("name", ["ccl_small"])
def test_merge_twice_is_refused(tmp_path, capsys, name):
    run, _ = _killed_run(tmp_path, name)
    assert cli.main(["merge", str(run)]) == 0
    before = (run / "results.json").read_bytes()
    assert cli.main(["merge", str(run)]) == 2
    assert "assembled already (status killed)" in capsys.readouterr().err
    assert (run / "results.json").read_bytes() == before
