"""`fleet world [SCENARIO] --out DIR`: build the world, write world.json and a map PNG."""

from __future__ import annotations

import json
import sys
import tomllib
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import TypeAdapter, ValidationError

from bus_sim.world import World, WorldConfig
from fleet.scenario.load import locate
from fleet.scenario.schema import Scenario

# The scenario's own `seed` (type and bounds): `fleet world` refuses what `fleet check` refuses
# (a seed above the schema's bound used to build a world that no run can have).
_SEED = TypeAdapter(Annotated[int, Scenario.model_fields["seed"]])


def load_world_scenario(path: str | None) -> tuple[WorldConfig, int]:
    """(WorldConfig from the [world] table, top-level seed) of a scenario TOML; defaults if None."""
    if path is None:
        return WorldConfig(), 0
    p = locate(path)  # the docs' `scenarios/...` from any folder; ScenarioError otherwise
    if not p.is_file():
        raise ValueError(f"scenario file {p} does not exist")
    try:
        doc = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"scenario {p} is not valid TOML: {e}") from e
    seed = doc.get("seed", 0)
    try:
        seed = _SEED.validate_python(seed, strict=True)
    except ValidationError as e:
        raise ValueError(f"scenario {p}: seed: {e.errors()[0]['msg']}, got {seed!r}") from None
    table = doc.get("world", {})
    if not isinstance(table, dict):
        raise ValueError(f"scenario {p}: [world] must be a table")
    return WorldConfig.model_validate(table), seed


def describe(world: World, with_embedding: bool = True) -> dict:
    """The JSON summary of a world (deterministic: no timings, no paths)."""
    sessions = []
    for date in world.dates:
        role = ("embedding" if date == world.embedding_date else
                "test" if date == world.test_date else "training")
        entry: dict = {"date": date, "role": role,
                       "session_id": world.session_id(date) if role == "training" else None}
        try:
            s = world.session(date)
        except ValueError as e:  # real-data source without this session
            entry.update(samples=0, available=False, reason=str(e))
            sessions.append(entry)
            continue
        entry.update(
            samples=len(s), available=True,
            duration_s=round(float(s.t[-1] - s.t[0]), 3),
            classes_present=int(len(np.unique(s.label))),
        )
        if with_embedding:
            x, y = world.features(date)
            entry["embedding_top1"] = round(float((x.argmax(1) == y).mean()), 4)
        sessions.append(entry)
    cfg = world.cfg
    g = world.grid
    return {
        "seed": world.seed,
        "config_digest": cfg.digest(),
        "source": cfg.source,
        "num_classes": world.num_classes,
        "embedding_date": world.embedding_date,
        "test_date": world.test_date,
        "sessions": sessions,
        "grid": {"size": g.size, "x_range_m": [round(g.x0, 3), round(g.x1, 3)],
                 "y_range_m": [round(g.y0, 3), round(g.y1, 3)],
                 "cell_to_class": g.cell_to_class.tolist()},
        "s2_patterns": [
            {"pattern": i + 1, "level": p.level, "min_samples": p.min_samples,
             "num_classes": world.s2_num_classes(i + 1)}
            for i, p in enumerate(cfg.s2_patterns)
        ],
        "cplanet": {"level": cfg.cplanet_level, "partitions": cfg.cplanet_partitions,
                    "cells_per_partition": world.cplanet_num_classes()},
    }


def plot_map(world: World, path: Path) -> None:
    """Trajectories by session, grid class cells, embedding and test sessions marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = world.grid
    fig, ax = plt.subplots(figsize=(11, 8), dpi=110)
    dx, dy = (g.x1 - g.x0) / g.size, (g.y1 - g.y0) / g.size
    for cell, cls in enumerate(g.cell_to_class):
        r, c = divmod(cell, g.size)
        x0, y0 = g.x0 + r * dx, g.y0 + c * dy
        face = (0.85, 0.9, 1.0) if cls >= 0 else (0.97, 0.97, 0.97)
        ax.add_patch(plt.Rectangle((y0, x0), dy, dx, facecolor=face, edgecolor="0.6", lw=0.5))
        if cls >= 0:
            ax.text(y0 + dy / 2, x0 + dx / 2, str(cls), ha="center", va="center", fontsize=6,
                    color="0.35")
    cmap = plt.get_cmap("viridis")
    for i, date in enumerate(world.dates):
        try:
            s = world.session(date)
        except ValueError:
            continue
        special = date in (world.embedding_date, world.test_date)
        if special:
            continue
        ax.plot(s.y, s.x, ".", ms=0.6, color=cmap(i / (len(world.dates) - 1)), alpha=0.5)
    for date, colour, label in ((world.embedding_date, "tab:red", "embedding"),
                                (world.test_date, "tab:orange", "test")):
        try:
            s = world.session(date)
        except ValueError:
            continue
        ax.plot(s.y, s.x, ".", ms=1.2, color=colour, label=f"{label} session {date}")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, len(world.dates) - 1))
    cb = fig.colorbar(sm, ax=ax, fraction=0.03)
    cb.set_label("session index (0 = 2012-01-08 ... 26 = 2013-04-05)")
    ax.set_xlim(g.y0, g.y1)
    ax.set_ylim(g.x0, g.x1)
    ax.set_aspect("equal")
    ax.set_xlabel("y east (m, NCLT local frame)")
    ax.set_ylabel("x north (m)")
    ax.set_title(f"NCLT campus world: {world.num_classes} classes on a {g.size}x{g.size} grid, "
                 f"27 sessions (seed {world.seed})")
    ax.legend(loc="lower left", markerscale=8, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def world_command(scenario_path: str | None, out_dir: str) -> int:
    """Build the world of a scenario and write world.json + world_map.png; returns exit code."""
    try:
        cfg, seed = load_world_scenario(scenario_path)
    except ValidationError as e:
        print(f"fleet world: invalid [world] table:\n{e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"fleet world: {e}", file=sys.stderr)
        return 2
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        world = World(cfg, seed=seed)
        summary = describe(world)
    except (ValueError, OSError) as e:
        print(f"fleet world: {e}", file=sys.stderr)
        return 1
    (out / "world.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot_map(world, out / "world_map.png")
    for s in summary["sessions"]:
        tag = {"embedding": " (embedding)", "test": " (test)"}.get(s["role"], "")
        print(f"{s['date']}  {s['samples']:6d} frames{tag}")
    print(f"num_classes = {summary['num_classes']}; wrote {out / 'world.json'} and "
          f"{out / 'world_map.png'}")
    return 0
