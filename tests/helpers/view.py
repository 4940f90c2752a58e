"""A golden recording rewritten with the plan, campus and outcome records a new run writes."""

from __future__ import annotations

from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.modes.select import planned_configs
from fleet.view import records as view_meta
from recordings.fleet_meta import Outcome, to_records
from recordings.mcap_io import McapLog, read_messages
from tests.helpers.paths import ROOT

GOLDEN = ROOT / "recordings" / "golden"


def robot_configs(sc, run_id: str):
    """The robots `fleet up` would spawn for this scenario (nothing is started)."""
    return planned_configs(sc, run_id, Path("unused"))


def with_records(name: str, out: Path) -> Path:
    """golden/<name>.mcap plus `plan`, `campus` and `outcome` records, as `fleet up` writes."""
    msgs, meta, complete = read_messages(GOLDEN / f"{name}.mcap")
    assert complete
    sc, _ = scenario_mod.load(str(GOLDEN / f"{name}.toml"))
    plan, campus = view_meta.build(sc, robot_configs(sc, meta["fleet"]["run_id"]))
    meta.update(to_records(plan, campus, Outcome(status="ok")))
    log = McapLog(out)
    try:
        for k, v in meta.items():
            log.metadata(k, v)
        for m in msgs:
            log.write(m.topic, m.data, log_time=m.log_time, publish_time=m.publish_time,
                      seq=m.sequence)
    finally:
        log.close()
    return out
