"""Every bound of the scenario schema, read from the schema itself, probed below, at and beyond."""

from __future__ import annotations

import json
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from bus_sim.world import WorldConfig
from fleet import scenario as sc
from fleet.cli import main as cli
from fleet.cli import world as world_cli
from fleet.scenario import schema

Key = tuple[str | int, ...]  # a TOML key path; 0 = the first table of an array of tables
RELATIONS = {"ge": "greater than or equal to", "gt": "greater than",
             "le": "less than or equal to", "lt": "less than"}


@dataclass(frozen=True)
class Bound:
    key: Key
    kind: str  # ge, gt, le, lt; min_length, max_length for lists
    value: float
    integer: bool

    def __str__(self) -> str:
        return f"{_dotted(self.key)}:{self.kind}={self.value}"


def _dotted(key: Key) -> str:
    return ".".join(str(k) for k in key)


def _models(ann: Any) -> Iterator[Any]:
    """The types inside an annotation: X of `X | None`, `list[X]`, `tuple[X, ...]`."""
    origin = typing.get_origin(ann)
    if origin in (typing.Union, types.UnionType):
        for a in typing.get_args(ann):
            if a is not type(None):
                yield from _models(a)
    else:
        yield ann


def walk(model: type[BaseModel], key: Key = ()) -> Iterator[tuple[Key, Any, FieldInfo]]:
    """(key, annotation, field) of every field of `model` and of every model nested in it."""
    for name, info in model.model_fields.items():
        for ann in _models(info.annotation):
            origin = typing.get_origin(ann)
            if origin in (list, tuple):
                yield (*key, name), ann, info
                elem = typing.get_args(ann)[0]
                if isinstance(elem, type) and issubclass(elem, BaseModel):
                    yield from walk(elem, (*key, name, 0))
            elif isinstance(ann, type) and issubclass(ann, BaseModel):
                yield from walk(ann, (*key, name))
            else:
                yield (*key, name), ann, info


def nested_models(model: type[BaseModel]) -> set[str]:
    out = {model.__name__}
    for info in model.model_fields.values():
        for ann in _models(info.annotation):
            for t in (ann, *typing.get_args(ann)):
                if isinstance(t, type) and issubclass(t, BaseModel):
                    out |= nested_models(t)
    return out


def bounds() -> list[Bound]:
    out = []
    for key, ann, info in walk(schema.Scenario):
        numeric = ann in (int, float)
        for m in info.metadata:
            for kind in (*RELATIONS, "min_length", "max_length"):
                value = getattr(m, kind, None)
                if value is None or (kind in RELATIONS) != numeric:
                    continue
                out.append(Bound(key, kind, value, ann is int or kind.endswith("length")))
    return out


# The bounds as they stand (2026-12): probed even if one vanishes from the schema (deleting
# `ge=0` from a Field must fail a test, not silently drop its probe). A bound added later is
# probed as found; a bound changed on purpose is changed here too.
PINNED = """
seed ge=0 le=2147483647
ccl.scenario ge=0 le=24
ccl.teachers ge=1 le=3
ccl.n ge=1 le=10000
ccl.p_k ge=1 le=4096
sweep.strategies min_length=1
sweep.n min_length=1
sweep.scenarios min_length=1
sweep.parallel ge=1 le=8
sweep.budgets_bytes max_length=1000
sweep.budget_window_s gt=0 le=3600
dsi.nodes ge=1 le=64
dsi.shards ge=1 le=64
dsi.late_join_after ge=0 le=24
dsi.sessions ge=1 le=25
dsi.pattern ge=1 le=32
dsi.lam gt=0 le=1000000.0
dsi.train_per_session ge=1 le=100000
dsi.test_per_session ge=1 le=100000
dsi.tau gt=0 le=1000.0
dsi.ccl_scenario ge=0 le=5
dsi.teacher_session ge=0 le=24
dsi.temperature gt=0 le=100
dsi.min_class_count ge=1 le=10000
dsi.districts ge=0 le=25
dsi.buffer ge=0 le=16384
dsi.buffer_seed ge=0 le=4294967295
dsi.eval_every ge=0 le=25
dsi.w_rtol gt=0 le=0.001
dsi.table_backbones min_length=1
dsi.table_descriptor_dim ge=16 le=16384
living.range_m gt=0 le=10000
living.tick_s gt=0 le=600
living.n ge=1 le=10000
living.p_k ge=1 le=4096
living.max_window_s gt=0 le=1000000.0
living.link.bandwidth_bps ge=0 le=1000000000000.0
living.link.latency_s ge=0 le=60
living.link.loss ge=0 lt=1
living.link.retries ge=0 le=100
living.link.backoff_s ge=0 le=60
living.robots ge=2 le=256
living.duration_s gt=0 le=10000000.0
living.real_time_factor ge=0 le=1000000.0
living.events.0.at_s ge=0 le=10000000.0
link.bandwidth_bps ge=0 le=1000000000000.0
link.latency_s ge=0 le=60
link.loss ge=0 lt=1
link.window_s ge=0 le=1000000.0
link.retries ge=0 le=100
link.backoff_s ge=0 le=60
encounters.0.bandwidth_bps ge=0 le=1000000000000.0
encounters.0.latency_s ge=0 le=60
encounters.0.loss ge=0 lt=1
encounters.0.window_s ge=0 le=1000000.0
encounters.0.retries ge=0 le=100
encounters.0.backoff_s ge=0 le=60
encounters.0.stage ge=1 le=1000
faults.0.stage ge=1 le=1000
faults.0.after_s ge=0 le=600
faults.0.loss ge=0 lt=1
learning.classes_per_robot ge=1 le=1000
learning.hidden ge=8 le=65536
learning.rr_k ge=1 le=1000
learning.oversample ge=1 le=1000
learning.r ge=0 le=1000
learning.mix ge=0.0 le=1.0
learning.distill_steps ge=1 le=1000000
world.nclt_camera ge=0 le=5
world.frame_period_s ge=0.2 le=30.0
world.segment_duration_s ge=10.0 le=1200.0
world.route_keep ge=0.1 le=1.0
world.reverse_prob ge=0.0 le=1.0
world.speed_jitter ge=0.0 le=0.5
world.pose_noise_m ge=0.0 le=10.0
world.heading_noise_deg ge=0.0 le=45.0
world.route_region ge=0.1 le=1.0
world.grid_size ge=2 le=50
world.grid_margin_m ge=0.0 le=100.0
world.s2_patterns.0.level ge=10 le=22
world.s2_patterns.0.min_samples ge=1 le=100000
world.cplanet_level ge=10 le=22
world.cplanet_partitions ge=1 le=32
world.obs_dim ge=8 le=1024
world.look_ahead_m ge=0.0 le=50.0
world.place_lengthscale_m ge=1.0 le=200.0
world.coarse_lengthscale_m ge=1.0 le=500.0
world.foliage_amp ge=0.0 le=5.0
world.snow_amp ge=0.0 le=5.0
world.weather_amp ge=0.0 le=5.0
world.lighting_amp ge=0.0 le=5.0
world.dynamic_rate ge=0.0 le=1.0
world.dynamic_strength ge=0.0 le=1.0
world.sensor_noise ge=0.0 le=5.0
world.nuisance_scale ge=0.0 le=5.0
world.embed_hidden ge=8 le=4096
world.embed_epochs ge=1 le=10000
world.embed_lr gt=0.0 le=1.0
world.embed_weight_decay ge=0.0 le=1.0
world.embed_temperature gt=0.0 le=100.0
world.embed_label_noise ge=0.0 le=0.95
world.descriptor_dim ge=16 le=16384
timeouts.ready_s gt=0 le=86400.0
timeouts.query_s gt=0 le=86400.0
timeouts.stage_s gt=0 le=86400.0
timeouts.shutdown_s gt=0 le=86400.0
"""


def pinned() -> list[Bound]:
    types_of = {key: ann for key, ann, _ in walk(schema.Scenario)}
    out = []
    for line in PINNED.strip().splitlines():
        dotted, *pairs = line.split()
        key = tuple(int(p) if p.isdigit() else p for p in dotted.split("."))
        for pair in pairs:
            kind, text = pair.split("=")
            integer = types_of.get(key) is int or kind.endswith("length")
            out.append(Bound(key, kind, int(text) if integer else float(text), integer))
    return out


def _same(a: Bound, b: Bound) -> bool:
    return (a.key, a.kind, float(a.value)) == (b.key, b.kind, float(b.value))


BOUNDS = bounds()
BOUNDS += [p for p in pinned() if not any(_same(p, b) for b in BOUNDS)]

# ------------------------------------------------------------- the minimal scenario per key

# Keys a table cannot go without (arrays of tables, the optional [sweep]).
REQUIRED: dict[Key, dict[str, Any]] = {
    ("sweep",): {"strategies": ["rr"], "n": [2]},
    ("encounters", 0): {"stage": 1},
    ("faults", 0): {"kind": "drop", "stage": 1},
    ("living", "events", 0): {"kind": "kill", "robot": "r01", "at_s": 0.0},
    ("world", "s2_patterns", 0): {"level": 17, "min_samples": 20},
}
PATTERNS_32 = [{"level": 17, "min_samples": 20}] * 32
# What makes a value at its bound reachable: the other keys it needs (key -> value).
CONTEXT: dict[Key, dict[Key, Any]] = {
    # A CCL run has at most 3 stages; a DSI run with 25 x 64 units of work has 1,600.
    ("faults", 0, "stage"): {("mode",): "dsi", ("faults", 0, "kind"): "restart",
                             ("faults", 0, "robot"): "dsi0", ("dsi", "shards"): 64},
    ("faults", 0, "after_s"): {("faults", 0, "kind"): "stop"},
    ("dsi", "nodes"): {("dsi", "shards"): 64},  # every node needs a unit of work
    ("dsi", "sessions"): {("dsi", "nodes"): 1},
    ("dsi", "late_join_after"): {("dsi", "nodes"): 2, ("dsi", "shards"): 2},
    ("dsi", "tau"): {("dsi", "labels"): "teacher"},  # tau filters teacher labels
    ("dsi", "pattern"): {("world", "s2_patterns"): PATTERNS_32},  # pattern p must exist
    ("living", "tick_s"): {("living", "duration_s"): 1e-4},  # at most 10^6 ticks
    ("living", "duration_s"): {("living", "tick_s"): 600.0},
    ("world", "place_lengthscale_m"): {("world", "coarse_lengthscale_m"): 500.0},
    ("world", "coarse_lengthscale_m"): {("world", "place_lengthscale_m"): 1.0},
}
# Bounds no scenario can reach: the values beside them are refused by fleet/scenario/checks.py
# (its reason here); beyond, the schema's own bound must still be what refuses.
UNREACHABLE = {(("encounters", 0, "stage"), "le"): "does not exist"}  # stages <= teachers <= 3
MODES = {"dsi": "dsi", "living": "living"}


def _nest(pairs: dict[Key, Any]) -> dict[str, Any]:
    root: dict[str, Any] = {}
    for key, value in pairs.items():
        node: Any = root
        for part, nxt in zip(key, key[1:], strict=False):
            if isinstance(node, list):
                while len(node) <= part:
                    node.append({})
                node = node[part]
            else:
                node = node.setdefault(part, [] if isinstance(nxt, int) else {})
        last = key[-1]
        if isinstance(node, list):
            while len(node) <= last:
                node.append({})
        node[last] = value
    return root


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"


def scenario_text(key: Key, value: Any) -> str:
    """A minimal scenario that sets `key` to `value` (and what that key needs beside it)."""
    pairs: dict[Key, Any] = {("name",): "bounds"}
    if key[0] in MODES:
        pairs[("mode",)] = MODES[key[0]]
    for table, required in REQUIRED.items():
        if key[:len(table)] == table:
            pairs.update({(*table, k): v for k, v in required.items()})
    pairs.update(CONTEXT.get(key, {}))
    pairs[key] = value
    return "".join(f"{k} = {_toml_value(v)}\n" for k, v in _nest(pairs).items())


def probes(b: Bound) -> list[tuple[float, bool]]:
    """(value, passes): just below, at and just above the bound."""
    step = 1 if b.integer else max(abs(b.value), 1.0) * 1e-9
    below, at, above = b.value - step, b.value, b.value + step
    if not b.integer:
        below, at, above = float(below), float(at), float(above)
    return {"ge": [(below, False), (at, True), (above, True)],
            "gt": [(below, False), (at, False), (above, True)],
            "le": [(below, True), (at, True), (above, False)],
            "lt": [(below, True), (at, False), (above, False)]}[b.kind]


def errors(text: str) -> list[str]:
    try:
        sc.parse(text, "s.toml")
    except sc.ScenarioError as e:
        return str(e).splitlines()
    return []


def _names(line: str, key: Key) -> bool:
    return f"invalid scenario: {_dotted(key)} (" in line or \
        f"invalid scenario: {_dotted(key)}:" in line


def _check(path: Path, text: str, capsys) -> tuple[int, str]:
    path.write_text(text)
    capsys.readouterr()
    rc = cli.main(["check", str(path)])
    return rc, capsys.readouterr().err


# ------------------------------------------------------------------------------- the tests


def test_the_walk_reaches_every_model_of_the_scenario() -> None:
    found = nested_models(schema.Scenario)
    assert {"CclConfig", "SweepConfig", "LinkConfig", "StageLink", "Fault", "LearningConfig",
            "Timeouts", "DsiConfig", "WorldConfig", "S2Pattern", "LivingConfig", "LivingEvent",
            "RadioLink"} <= found
    found_bounds = bounds()
    keys = {_dotted(b.key) for b in found_bounds}
    assert {"seed", "ccl.n", "sweep.parallel", "sweep.budget_window_s", "link.loss",
            "encounters.0.stage", "encounters.0.latency_s", "faults.0.stage", "faults.0.loss",
            "learning.hidden", "timeouts.ready_s", "dsi.nodes", "dsi.tau", "world.grid_size",
            "world.s2_patterns.0.level", "living.robots", "living.tick_s", "living.link.loss",
            "living.events.0.at_s", "sweep.strategies", "dsi.table_backbones"} <= keys
    assert len(found_bounds) > 150
    assert set(CONTEXT) | {k for k, _ in UNREACHABLE} <= {b.key for b in BOUNDS}


@pytest.mark.parametrize("bound", [b for b in BOUNDS if b.kind in RELATIONS], ids=str)
def test_each_bound_admits_up_to_it_and_refuses_beyond_naming_the_key(
        bound: Bound, tmp_path: Path, capsys) -> None:
    unreachable = UNREACHABLE.get((bound.key, bound.kind))
    for value, passes in probes(bound):
        text = scenario_text(bound.key, value)
        got = errors(text)
        rc, err = _check(tmp_path / "s.toml", text, capsys)
        if passes and unreachable is None:
            assert got == [], (value, text, got)
            assert rc == 0, (value, err)
            continue
        if passes:  # refused by a later check, not by this bound
            assert got and all(_names(g, bound.key) and unreachable in g for g in got), got
        else:
            assert any(_names(g, bound.key) and RELATIONS[bound.kind] in g for g in got), \
                (value, text, got)
        assert rc == 2 and _dotted(bound.key) in err, (value, rc, err)


# Lists whose length is bounded: valid distinct elements, as many as asked for.
ELEMENTS = {
    ("sweep", "strategies"): lambda k: ["rr", "entropy", "boundary", "us"][:k],
    ("sweep", "n"): lambda k: list(range(1, k + 1)),
    ("sweep", "scenarios"): lambda k: list(range(k)),
    ("sweep", "budgets_bytes"): lambda k: list(range(1, k + 1)),
    ("dsi", "table_backbones"): lambda k: ["netvlad", "anyloc", "mixvpr"][:k],
}


@pytest.mark.parametrize("bound", [b for b in BOUNDS if b.kind not in RELATIONS], ids=str)
def test_each_list_length_bound(bound: Bound, tmp_path: Path, capsys) -> None:
    make = ELEMENTS[bound.key]  # a new length bound: say here how to fill the list
    n = int(bound.value)
    cases = [(n - 1, False), (n, True)] if bound.kind == "min_length" else \
        [(n, True), (n + 1, False)]
    for length, passes in cases:
        if length < 0:
            continue
        text = scenario_text(bound.key, make(length))
        got = errors(text)
        rc, err = _check(tmp_path / "s.toml", text, capsys)
        if passes:
            assert got == [] and rc == 0, (length, got, err)
        else:
            assert any(_names(g, bound.key) for g in got), (length, got)
            assert rc == 2


# The sweep's lists check their values in a validator (schema._SWEEP_LISTS), pinned as above.
SWEEP_PINNED = {"n": (1, 10_000), "scenarios": (0, 24), "budgets_bytes": (1, 10**12)}
SWEEP_BOUNDS = sorted({(name, lo, hi) for name, (_, lo, hi, _) in schema._SWEEP_LISTS.items()}
                      | {(name, lo, hi) for name, (lo, hi) in SWEEP_PINNED.items()})


@pytest.mark.parametrize(("name", "lo", "hi"), SWEEP_BOUNDS)
def test_the_sweeps_lists_hold_values_in_their_stated_bounds(name: str, lo: int, hi: int) -> None:
    key = ("sweep", name)
    for value, passes in ((lo - 1, False), (lo, True), (hi, True), (hi + 1, False)):
        got = errors(scenario_text(key, [value]))
        if passes:
            assert got == [], (value, got)
        else:
            assert any(_names(g, key) for g in got), (value, got)


class _Stub:
    """Stands in for the world: `fleet world` got past its input checks, nothing is built."""

    def __init__(self, cfg: Any, seed: int) -> None:
        raise ValueError(f"stub world: accepted seed {seed}")


WORLD_BOUNDS = [b for b in BOUNDS if b.key[0] in ("seed", "world") and b.kind in RELATIONS]


@pytest.mark.parametrize("bound", WORLD_BOUNDS, ids=str)
def test_fleet_world_and_fleet_check_agree_on_each_world_and_seed_bound(
        bound: Bound, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(world_cli, "World", _Stub)
    for value, _ in probes(bound):
        text = scenario_text(bound.key, value)
        checked, _ = _check(tmp_path / "s.toml", text, capsys)
        rc = cli.main(["world", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")])
        err = capsys.readouterr().err
        if checked == 0:
            assert rc == 1 and "stub world: accepted" in err, (value, rc, err)
        else:
            assert rc == 2 and str(bound.key[-1]) in err, (value, rc, err)


def test_fleet_world_builds_the_world_of_the_largest_seed(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(world_cli, "plot_map", lambda world, path: path.write_bytes(b""))
    (seed_le,) = [b for b in BOUNDS if b.key == ("seed",) and b.kind == "le"]
    path = tmp_path / "s.toml"
    path.write_text(scenario_text(("seed",), int(seed_le.value))
                    + "[world]\nframe_period_s = 10.0\nembed_epochs = 1\n")
    assert cli.main(["check", str(path)]) == 0
    assert cli.main(["world", str(path), "--out", str(tmp_path / "o")]) == 0
    assert json.loads((tmp_path / "o" / "world.json").read_text())["seed"] == seed_le.value


def test_a_dsi_pattern_the_world_lacks_is_refused_not_a_traceback(tmp_path: Path,
                                                                   capsys) -> None:
    # [dsi] pattern is bounded by 32, but the pattern must be one of [world] s2_patterns (5 by
    # default): `fleet check` used to pass the schema, then die in the world with a traceback.
    have = len(WorldConfig().s2_patterns)
    for pattern, passes in ((have, True), (have + 1, False), (32, False)):
        text = f'name = "bounds"\nmode = "dsi"\ndsi = {{ pattern = {pattern} }}\n'
        got = errors(text)
        rc, err = _check(tmp_path / "s.toml", text, capsys)
        if passes:
            assert got == [] and rc == 0, (pattern, got, err)
        else:
            assert any(_names(g, ("dsi", "pattern")) for g in got), got
            assert rc == 2 and "dsi.pattern" in err and "Traceback" not in err
