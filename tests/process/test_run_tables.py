"""What a run shows a person, per mode, on small real runs (issue 28): the terminal table's
columns say what they hold and its outcome column names what failed and the robot; progress
counts what the mode does; every channel of every mode's `fleet export --json` opens in
Foxglove (tests/helpers/foxglove.py); docs/api.md's Python blocks run on a CCL and a
living-fleet run folder."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from tests.helpers.fleet_runs import replace_exactly, run_fleet
from tests.helpers.foxglove import check_export
from tests.helpers.live import live_scenario
from tests.helpers.paths import ROOT

pytestmark = [pytest.mark.process, pytest.mark.timeout(900)]

SWEEP = """
name = "sweep-small"
seed = 3
[ccl]
p_enc = "f16"
[sweep]
strategies = ["rr", "entropy"]
n = [1]
scenarios = [2]
upper_bound = false
[learning]
hidden = 32
"""
WIDE = {"COLUMNS": "250"}  # rich wraps nothing: one table row per line


def _faults_text() -> str:
    text = (ROOT / "scenarios" / "faults.toml").read_text()
    text = replace_exactly(text, "hidden = 1024", "hidden = 64")
    return replace_exactly(text, "n = 10\n", "n = 2\n")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """mode -> (run folder, what `fleet up` printed): four small runs, one after another."""
    tmp = tmp_path_factory.mktemp("runs")
    (tmp / "faults.toml").write_text(_faults_text())
    (tmp / "sweep.toml").write_text(SWEEP)
    scenarios = {"faults": tmp / "faults.toml",
                 "living": live_scenario(tmp, "living", duration=100),
                 "dsi": ROOT / "recordings" / "golden" / "dsi_small.toml",
                 "sweep": tmp / "sweep.toml"}
    out = {}
    for name, toml in scenarios.items():
        folder = tmp / name
        proc = run_fleet("up", str(toml), "--out", str(folder), timeout=600, env=WIDE)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[name] = (folder, proc.stderr)
    return out


def _table(text: str) -> tuple[list[str], list[list[str]]]:
    """The results table's header and rows (rich's box characters split the cells)."""
    lines = text.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.startswith("┃"))
    header = [c.strip() for c in lines[head].strip("┃").split("┃")]
    rows = [[c.strip() for c in ln.strip("│").split("│")] for ln in lines[head + 1:]
            if ln.startswith("│")]
    return header, rows


def _no_leaks(text: str) -> None:
    assert not re.search(r"\.py:\d+\s*$", text, re.M), "a log line ends with a source line"
    assert "{'" not in text, "a Python dict leaked into the terminal"


def test_the_faults_table_names_the_failed_encounter_and_the_robot(runs):
    folder, text = runs["faults"]
    _no_leaks(text)
    header, rows = _table(text)
    assert header == ["stage", "teacher met", "top-1 acc.", "macro acc.",
                      "pseudo-samples received", "payload bytes", "message bytes",
                      "fault injected", "outcome"]
    by_stage = {r[0]: dict(zip(header, r, strict=True)) for r in rows}
    assert by_stage["2"]["teacher met"] == "teacher2" and by_stage["2"]["fault injected"] == \
        "kill teacher2"
    assert by_stage["2"]["outcome"].startswith("no reply from teacher2's ")
    assert by_stage["3"]["fault injected"] == "stop teacher3"
    assert by_stage["3"]["outcome"].startswith("no reply from teacher3's ")
    assert by_stage["0"]["outcome"] == by_stage["1"]["outcome"] == "ok"
    assert "ok, 2 of 4 rows failed" in text
    assert re.search(r"stage 2 \(teacher2\): .*FAILED: no reply from teacher2's", text)
    res = json.loads((folder / "results.json").read_text())
    assert by_stage["1"]["pseudo-samples received"] == str(res["stages"][1]["pseudo_samples"])


def test_the_living_table_says_what_it_holds_and_progress_counts_encounters(runs):
    folder, text = runs["living"]
    _no_leaks(text)
    header, rows = _table(text)
    assert header == ["robot", "ticks", "top-1 first", "top-1 last", "macro last",
                      "classes known", "encounters", "exchanges learned/asked",
                      "KT bytes received", "outcome"]
    f = json.loads((folder / "results.json").read_text())["living"]
    robots = {r["id"]: r for r in f["robots"]}
    assert [r[0] for r in rows] == sorted(robots)
    met = {r: sum(r in e["robots"] for e in f["encounters"]) for r in robots}
    for row in rows:
        cell = dict(zip(header, row, strict=True))
        r = robots[cell["robot"]]
        assert cell["classes known"] == f"{r['classes_start']} -> {r['classes_end']}"
        assert cell["ticks"] == f"{r['first_t']}-{r['last_t']}" and r["last_t"] == f["ticks"] - 1
        assert cell["encounters"] == str(met[cell["robot"]])
        asked = [e for e in f["exchanges"] if e["student"] == cell["robot"]]
        assert cell["exchanges learned/asked"] == (
            f"{sum(e['outcome'] == 'learned' for e in asked)}/{len(asked)}")
        assert cell["KT bytes received"] == f"{r['kt_bytes']:,}" and cell["outcome"] == "ok"
    n = f["counts"]
    assert f"ticks ({n['encounters']} encounters, {n['exchanges']} exchanges)" in text
    assert f"{f['ticks']}/{f['ticks']}" in text and "stages" not in text.split("┏")[0]
    assert "pseudo-samples" not in text and "teacher" not in header


def test_the_dsi_table_counts_samples_and_sessions(runs):
    folder, text = runs["dsi"]
    _no_leaks(text)
    header, rows = _table(text)
    assert header == ["node", "sessions trained", "samples in W", "top-1 acc.", "macro acc.",
                      "test frames", "fetched bytes", "outcome"]
    dsi = json.loads((folder / "results.json").read_text())["dsi"]
    cells = [dict(zip(header, r, strict=True)) for r in rows]
    assert sum(int(c["sessions trained"]) for c in cells) == len(dsi["sessions"]) == 5
    for c in cells:
        assert c["samples in W"] == str(dsi["evals"][c["node"]]["count"])
        assert c["outcome"] == "ok"
    assert "sessions" in text and "5/5" in text and "stage" not in header


def test_the_sweep_table_is_per_condition(runs):
    _, text = runs["sweep"]
    header, rows = _table(text)
    assert header[:3] == ["strategy", "n", "scenario j"] and header[-1] == "outcome"
    assert sorted(r[0] for r in rows) == ["entropy", "rr"]
    assert "after the last teacher" in text


def test_every_channel_of_every_modes_export_opens_in_foxglove(runs, tmp_path):
    for name, (folder, _) in runs.items():
        out = tmp_path / f"{name}.json.mcap"
        proc = run_fleet("export", str(folder / "fleet.mcap"), "--json", "-o", str(out))
        assert proc.returncode == 0, proc.stderr
        messages = json.loads((folder / "results.json").read_text())["mcap"]["messages"]
        assert check_export(out) == messages > 0, name


def _api_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)


@pytest.mark.parametrize("mode", ["faults", "living"])
def test_docs_api_blocks_run_on_a_ccl_and_a_living_run(runs, mode):
    folder, _ = runs[mode]
    blocks = _api_blocks()
    assert len(blocks) >= 3 and 'os.environ["RUN"]' in blocks[0]
    env = {**os.environ, "RUN": str(folder)}
    first = subprocess.run([sys.executable, "-c", blocks[0]], capture_output=True, text=True,
                           env=env, timeout=120, cwd=ROOT)
    assert first.returncode == 0, first.stderr
    lines = first.stdout.splitlines()
    kind = "ccl" if mode == "faults" else "living"
    assert lines[0].startswith(f"Run({str(folder)!r}, mode={kind!r}")
    columns = lines[1].split()
    assert columns[:4] == (["student", "strategy", "n", "stage"] if mode == "faults" else
                           ["t", "t_s", "robots", "top1_mean"])
    assert len(lines) >= 4  # a header and rows
    every = subprocess.run([sys.executable, "-c", "\n".join(blocks)], capture_output=True,
                           text=True, env=env, timeout=120, cwd=ROOT)
    assert every.returncode == 0, every.stderr
