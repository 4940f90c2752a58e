"""The science run's plan, scenarios, claims and reports (in-process, on constructed rows)."""

from __future__ import annotations

import csv
import json

import pytest

from fleet.modes.ccl.claims import claims
from fleet.modes.ccl.report import CSV_COLUMNS
from fleet.scenario import parse
from studies.ccl import report as ccl_science_report
from studies.ccl import science as ccl_science


def test_plans_validate_and_cover_the_issue() -> None:
    full = ccl_science.plan("full")
    reduced = ccl_science.plan("reduced")
    main = [s for s in full if (s.level, s.variant) == ("default", "rrf-100")]
    assert {s.seed for s in main} == {0, 1, 2}
    assert {"ccrr", "mixup-rr", "mixup-entropy", "prior", "prior-rr"} <= set(main[0].strategies)

    def cells(specs, level="default", variant="rrf-100"):
        return [(s.seed, st, n, j) for s in specs if (s.level, s.variant) == (level, variant)
                for st in s.strategies for n in s.n for j in s.scenarios]

    # The full plan is the reduced one and its complement: every cell once, so it resumes
    # from the reduced runs and runs nothing twice.
    assert full[:len(reduced)] == reduced
    assert len({s.name for s in full}) == len(full)
    got = cells(full)
    assert len(got) == len(set(got)) == 3 * 11 * 7 * 6
    assert {n for _, _, n, _ in got} == set(ccl_science.FULL_N)
    assert {j for *_, j in got} == set(range(6))
    hard = cells(full, "hard")
    assert len(hard) == len(set(hard)) == 3 * 7 * 4 * 6
    assert sum(s.conditions for s in full) == 2538 and sum(s.conditions for s in reduced) == 448
    assert {s.level for s in full} == {"default", "medium", "hard"}
    assert {s.variant for s in full} == {"rrf-100", "cpm-100", "rrf-64"}
    for spec in full + ccl_science.plan("reduced"):
        sc = parse(ccl_science.scenario_text(spec))
        assert sc.seed == spec.seed and sc.sweep.strategies == spec.strategies
        assert sc.world.grid_classes == ("populated" if spec.variant == "rrf-64" else "all")
    hard = parse(ccl_science.scenario_text(next(s for s in full if s.level == "hard")))
    assert hard.world.embed_label_noise == 0.5 and hard.world.route_region == 0.4
    # Plan seeds: the same conditions, one run per (level, variant, seed) on its whole grid,
    # under names no run of the other plans has (the two can share an output folder).
    seeds = ccl_science.plan("seeds")
    assert len(seeds) == 11 and sum(s.conditions for s in seeds) == 2538
    for level, variant in {(s.level, s.variant) for s in full}:
        assert sorted(cells(seeds, level, variant)) == sorted(cells(full, level, variant))
    assert not {s.name for s in seeds} & {s.name for s in full}
    assert [s.name for s in seeds if s.upper_bound] == ["default-rrf-100-s0-all"]
    ext = parse(ccl_science.scenario_text(seeds[0]))  # the extended sweep, seed 0
    base = parse(ccl_science.BASE.read_text())
    assert (ext.sweep.strategies, ext.sweep.n, ext.sweep.scenarios) == (
        base.sweep.strategies, base.sweep.n, base.sweep.scenarios)
    with pytest.raises(ValueError):
        ccl_science.plan("bigger")


def _rows(acc) -> list[dict]:
    """Rows for strategies x N x 2 seeds; acc(strategy, n, stage) gives the accuracy."""
    out = []
    for s in ("us", "rr", "entropy", "replay", "prior", "mixup-rr", "boundary"):
        for n in (1, 20):
            for seed in (0, 1):
                for stage in range(4):
                    out.append({"strategy": s, "n": n, "scenario": 0, "seed": seed,
                                "stage": stage, "accuracy": acc(s, n, stage) + 0.001 * seed,
                                "macro_accuracy": 0.1, "retention": 0.5,
                                "pseudo_samples": 10, "bytes": 100 if s != "replay" else 1000,
                                "message_bytes": 0, "query_bytes": 0, "self_samples": 0,
                                "teacher_queries": 0})
    return out


def test_claims_follow_their_rules() -> None:
    order = {"us": 0.1, "prior": 0.2, "rr": 0.3, "entropy": 0.4, "boundary": 0.45,
             "mixup-rr": 0.48, "replay": 0.5}
    good = claims(_rows(lambda s, n, st: 0.05 if st == 0 else order[s] + 0.01 * n))
    verdict = {t: ok for t, _, ok, _ in good}
    assert all(verdict.values()), good
    # Flat in N and below the stage-0 student: both new claims fail, and say where.
    flat = claims(_rows(lambda s, n, st: 0.6 if st == 0 else order[s]))
    by = {t: (ok, d) for t, _, ok, d in flat}
    assert by["Accuracy improves with N for all strategies"][0] is False
    assert by["CCL beats the stage-0 student"][0] is False
    assert "14 of 14 cells" in by["CCL beats the stage-0 student"][1]
    missing = claims([r for r in _rows(lambda s, n, st: 0.3) if r["strategy"] != "replay"])
    assert {t: ok for t, _, ok, _ in missing}["Replay performs best"] is None


def test_reports_from_runs(tmp_path) -> None:
    specs = [ccl_science.RunSpec("default", "rrf-100", 0, ["rr"], [1, 20], [0]),
             ccl_science.RunSpec("hard", "rrf-100", 0, ["rr"], [1, 20], [0]),
             ccl_science.RunSpec("medium", "rrf-100", 1, ["rr"], [1], [0])]  # never ran
    order = {"us": 0.1, "prior": 0.2, "rr": 0.3, "entropy": 0.4, "boundary": 0.45,
             "mixup-rr": 0.48, "replay": 0.5}
    for spec in specs[:2]:
        d = tmp_path / ccl_science.RUNS / spec.name
        d.mkdir(parents=True)
        with open(d / "results.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
            w.writeheader()
            w.writerows(_rows(lambda s, n, st: order[s] * st / 3))
        (d / "levels.json").write_text(json.dumps({"num_classes": 100.0, "chance_uniform": 0.01,
                                                   "chance_majority": 0.05}))
        (d / "stage_refs.json").write_text(json.dumps({"0": [
            {"stage": s, "known": 10 * (s + 1), "coverage": 0.2 * (s + 1),
             "joint_accuracy": 0.15 * (s + 1), "joint_macro": 0.1} for s in range(4)]}))
    meta = {"command": "python -m studies.ccl.science", "plan": "reduced",
            "runs": [{"name": s.name, "level": s.level, "variant": s.variant, "seed": s.seed,
                      "conditions": s.conditions, "status": "ok", "wall_seconds": 60.0,
                      "refs_seconds": 5.0} for s in specs]}
    ccl_science_report.write_all(tmp_path, specs, meta, runs=ccl_science.RUNS,
                                 knobs=ccl_science.LEVELS)
    summary = (tmp_path / "summary.md").read_text()
    assert "coverage ceiling" in summary and "retention" in summary and "0.800 ± 0.000" in summary
    assert (tmp_path / "fig_c.png").stat().st_size > 0
    assert (tmp_path / "fig_c_stages.png").stat().st_size > 0
    diff = (tmp_path / "difficulty.md").read_text()
    assert "Level `default`" in diff and "Level `hard`" in diff and "medium" not in diff.split(
        "at a glance")[1]
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["seeds"] == [0, 1] and res["wall_seconds"] == 180.0
    for seed in ("0", "1"):  # each seed's runs: their conditions and summed wall times
        mine = [s for s in specs if str(s.seed) == seed]
        main = [s for s in mine if (s.level, s.variant) == ("default", "rrf-100")]
        assert res["per_seed"][seed] == {
            "conditions": sum(s.conditions for s in mine), "wall_seconds": 60.0 * len(mine),
            "refs_seconds": 5.0 * len(mine),
            "default_level": {"conditions": sum(s.conditions for s in main),
                              "wall_seconds": 60.0 * len(main)}}
    assert "per seed: seed 0: " in summary and "of which the default level" in summary
    with open(tmp_path / "results.csv") as fh:
        got = list(csv.DictReader(fh))
    assert {r["level"] for r in got} == {"default", "hard"} and "seed" in got[0]


def test_stage_references_are_reused_per_seed_and_scenario(tmp_path) -> None:
    a = ccl_science.RunSpec("default", "rrf-100", 0, ["rr"], [1], [0])
    b = ccl_science.RunSpec("default", "rrf-100", 0, ["rr"], [2], [0, 1], part="-n2")
    other = ccl_science.RunSpec("default", "rrf-100", 1, ["rr"], [1], [1])
    for spec, j in ((a, "0"), (other, "1")):
        (tmp_path / spec.name).mkdir()
        refs_file = tmp_path / spec.name / "stage_refs.json"
        refs_file.write_text(json.dumps({j: [{"seed": spec.seed}]}))
    assert ccl_science.sibling_refs(b, tmp_path) == {"0": [{"seed": 0}]}  # not seed 1's j = 1
    specs = [a, b, other]
    refs = {a.name: {"0": [{"stage": 0, "v": 1}]},
            b.name: {"0": [{"stage": 0, "v": 1}], "1": [{"stage": 0, "v": 2}]}}
    assert ccl_science_report.ref_rows(specs, refs, "default", "rrf-100") == [
        {"stage": 0, "v": 1}, {"stage": 0, "v": 2}]


def test_references_two_at_a_time_are_the_serial_ones(tmp_path) -> None:
    # A run's task computes its stage references in two processes (studies.ccl.refs); each
    # scenario's are computed on their own, so they must equal one in-process call over both.
    from fleet.modes.ccl.ceilings import stage_references
    from studies.engine import RunContext

    spec = ccl_science.RunSpec("default", "rrf-100", 0, ["rr"], [1], [0, 1])
    toml = tmp_path / "small.toml"
    toml.write_text(ccl_science.scenario_text(spec).replace("hidden = 4096", "hidden = 16"))
    sc = parse(toml.read_text())
    assert sc.learning.hidden == 16
    serial = stage_references(sc.world, sc.learning, sc.seed, [0, 1], sc.ccl.teachers)
    ctx = RunContext(tmp_path, "test")
    assert ccl_science.references(ctx, toml, [0, 1]) == serial
    assert ccl_science.references(ctx, toml, [1]) == {"1": serial["1"]}


def test_a_run_brings_back_what_the_reports_read(tmp_path) -> None:
    run = tmp_path / "default-rrf-100-s0-all"
    (run / "robots").mkdir(parents=True)
    (run / "robots" / "j0-student0.mcap").write_bytes(b"x")
    (run / "fleet.mcap").write_bytes(b"x")
    with pytest.raises(FileNotFoundError, match="lacks levels.json"):  # not finished
        ccl_science.kept_files(run)
    assert not ccl_science.finished(run)
    for f in ccl_science.KEPT:
        (run / f).write_text("{}")
    assert ccl_science.finished(run)
    assert ccl_science.kept_files(run) == {f: b"{}" for f in ccl_science.KEPT}


def test_smoke_plan_is_small_and_valid() -> None:
    smoke = ccl_science.plan("smoke")
    assert len(smoke) >= 4 and len({s.name for s in smoke}) == len(smoke)
    for spec in smoke:
        sc = parse(ccl_science.scenario_text(spec))
        assert sc.learning.hidden == 64 and sc.sweep.scenarios == [0] and sc.ccl.teachers == 1
        assert spec.conditions == 2
    names = {s.name for p in ("seeds", "full") for s in ccl_science.plan(p)}
    assert not names & {s.name for s in smoke}
