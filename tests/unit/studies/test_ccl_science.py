"""The science run's plan, scenarios, claims and reports (in-process, on constructed rows)."""

from __future__ import annotations

import csv
import json

import pytest

from fleet.modes.ccl.claims import MARGIN, claims, paired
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
    # Beside them the headroom level (issue 32) on the levels' grid: 3 x 7 x 4 x 6 more.
    seeds = ccl_science.plan("seeds")
    assert len(seeds) == 14 and sum(s.conditions for s in seeds) == 2538 + 504
    for level, variant in {(s.level, s.variant) for s in full}:
        assert sorted(cells(seeds, level, variant)) == sorted(cells(full, level, variant))
    room = cells(seeds, "headroom")
    assert len(room) == len(set(room)) == 3 * 7 * 4 * 6 and sorted(room) == sorted(
        cells(seeds, "hard"))
    room_sc = parse(ccl_science.scenario_text(next(s for s in seeds if s.level == "headroom")))
    default0 = parse(ccl_science.scenario_text(seeds[0]))  # K and the embedding differ, only
    assert room_sc.learning.classes_per_robot == 30 and room_sc.world.embed_label_noise == 0.4
    assert room_sc.learning.model_copy(update={"classes_per_robot": 10}) == default0.learning
    assert room_sc.world.model_copy(update={"embed_label_noise": 0.0}) == default0.world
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
    verdict = {t: v for t, _, v, _ in good}
    assert set(verdict.values()) == {"supported"}, good
    # Flat in N (a tie: no student improves) and below the stage-0 student (decided against
    # in every cell): each says so with its paired numbers.
    flat = claims(_rows(lambda s, n, st: 0.6 if st == 0 else order[s]))
    by = {t: (v, d) for t, _, v, d in flat}
    assert by["Accuracy improves with N for all strategies"][0] == "tie"
    assert by["CCL beats the stage-0 student"][0] == "not supported"
    assert "14 paired comparisons, n = 2 students: 0 decided its way, 0 ties, 14 against" in by[
        "CCL beats the stage-0 student"][1]
    missing = claims([r for r in _rows(lambda s, n, st: 0.3) if r["strategy"] != "replay"])
    assert {t: v for t, _, v, _ in missing}["Replay performs best"] == "not run"


def test_paired_difference_and_the_tie_rule() -> None:
    import numpy as np
    from scipy import stats as sps

    rng = np.random.default_rng(0)
    students = [(seed, j) for seed in range(3) for j in range(6)]
    base = dict(zip(students, rng.uniform(0.2, 0.6, len(students)), strict=True))
    noise = dict(zip(students, rng.normal(0.03, 0.02, len(students)), strict=True))
    a = {k: base[k] + noise[k] for k in students}
    d = paired("a", "b", a, base)
    ref = sps.ttest_rel(list(a.values()), list(base.values()))
    lo, hi = ref.confidence_interval(0.95)
    assert d.n == 18 and abs(d.t - ref.statistic) < 1e-9
    assert abs(d.lo - lo) < 1e-12 and abs(d.hi - hi) < 1e-12
    assert d.wins == sum(noise[k] > 0 for k in students) and d.sign == 1
    # The students differ by far more than a and b (sd of b ~0.12): a comparison of means
    # with their sd would call this a tie; the paired one decides it.
    assert float(np.std(list(base.values()))) > 4 * abs(d.mean)
    # Decided only when the interval excludes 0 AND |mean| >= MARGIN.
    tiny = paired("a", "b", {k: base[k] + 0.5 * MARGIN for k in students}, base)
    assert tiny.lo > 0 and tiny.sign == 0
    wide = paired("a", "b", {k: base[k] + (0.05 if k[1] % 2 else -0.04) for k in students},
                  base)
    assert wide.lo < 0 < wide.hi and wide.sign == 0
    below = paired("b", "a", base, a)
    assert below.sign == -1 and below.wins == 18 - d.wins
    one = paired("a", "b", {(0, 0): 0.5}, {(0, 0): 0.1})
    assert one.n == 1 and one.sign == 0  # one student: no interval, never decided
    # Only the students both ran are paired.
    assert paired("a", "b", a, {k: base[k] for k in students[:5]}).n == 5


def test_claims_are_judged_on_pairs_not_means() -> None:
    """Replay a consistent 0.02 above mixup-rr in every student, the students spread widely:
    supported; a consistent 0.005 (below MARGIN) is a tie, however small its interval."""
    spread = {(seed, j): 0.1 * j + 0.03 * seed for seed in range(3) for j in range(6)}

    def rows(gap):
        order = {"us": 0.0, "prior": 0.1, "rr": 0.2, "entropy": 0.3, "boundary": 0.35,
                 "mixup-rr": 0.4, "replay": 0.4 + gap}
        return [{"strategy": s, "n": n, "scenario": j, "seed": seed, "stage": st,
                 "accuracy": 0.01 if st == 0 else v + order[s] + 0.001 * n,
                 "retention": 0.5, "bytes": 100, "query_bytes": 0}
                for (seed, j), v in spread.items() for s in order for n in (1, 20)
                for st in (0, 3)]

    best = {t: (v, d) for t, _, v, d in claims(rows(0.02))}["Replay performs best"]
    assert best[0] == "supported" and "replay@20 − mixup-rr@20 +0.020" in best[1]
    assert "18/18 wins" in best[1]
    assert {t: v for t, _, v, _ in claims(rows(0.005))}["Replay performs best"] == "tie"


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
    # The headroom criterion on every level: Replay 0.5 at N = 20 is 0.83 of joint supervised
    # 0.6, below the coverage ceiling 0.8, and joint equals the default level's.
    assert "| hard | 0.600 | 0.800 | replay 0.500 (0.83) | replay N=1 0.500 | yes | yes | yes | " \
        "**yes** |" in diff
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
