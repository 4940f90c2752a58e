"""`fleet replay RUN.mcap`: rebuild the fleet from a recording and check it answers identically."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from fleet import scenario as scenario_mod
from fleet.progress import Progress
from fleet.results import package_version
from fleet.supervisor import (
    FleetPlan,
    RunFailed,
    RunState,
    ask_raw,
    record_stage,
    up,
    wait_exit,
)
from protocol import messages as m
from recordings import replay
from recordings.mcap_io import iter_fleet


def replay_command(path: str, out: str | None, quiet: bool, exact: bool = False) -> int:
    try:
        rec = replay.load(path)
        sc = scenario_mod.parse(rec.scenario_text, f"{path} (recorded scenario)")
    except (OSError, ValueError) as e:
        print(f"fleet replay: {e}", file=sys.stderr)
        return 2
    if rec.metadata.get("version") != package_version():
        print(f"fleet replay: note: recorded with version {rec.metadata.get('version')}, "
              f"replaying with {package_version()}", file=sys.stderr)
    def resend(bus, sc_, fleet: FleetPlan, state: RunState, progress: Progress) -> None:
        # Each supervisor identity's recorded requests, verbatim, in its own send order.
        for r in rec.requests_from(bus.robot):
            reply = ask_raw(bus, r.topic, r.data, sc_.timeouts.stage_s)
            if isinstance(reply, m.StageReport):
                record_stage(state, progress, reply, None)
        wait_exit(fleet.procs, sc_.timeouts.shutdown_s)

    out_dir = Path(out) if out else Path(tempfile.mkdtemp(prefix="fleet-replay-"))
    if sc.mode == "dsi":
        from fleet.dsi_run import record as dsi_record
        from fleet.dsi_run import up_dsi
        from protocol import keys

        def resend_dsi(bus, sc_, plan, state, progress, outcome) -> None:
            # The supervisor's recorded requests, verbatim, in its send order.
            for r in rec.requests_from(bus.robot):
                reply = ask_raw(bus, r.topic, r.data, sc_.timeouts.stage_s)
                dsi_record(outcome, keys.parse(r.topic)[1], reply, progress)
            wait_exit(plan.procs, sc_.timeouts.shutdown_s)

        code = up_dsi(sc, rec.scenario_text, out_dir, run_id=rec.run_id, quiet=quiet,
                      driver=resend_dsi)
    else:
        code = up(sc, rec.scenario_text, out_dir, run_id=rec.run_id, quiet=quiet,
                  driver=resend)
    fresh = list(iter_fleet(out_dir / "fleet.mcap"))
    verdict = replay.compare(rec.messages, fresh, exact=exact)
    print(f"fleet replay: {verdict.summary()}", file=sys.stderr)
    if verdict.verdict == replay.DIVERGED:
        print(f"fleet replay: DIVERGED ({len(rec.messages)} recorded, {len(fresh)} replayed "
              f"messages); replay run in {out_dir}", file=sys.stderr)
        return 1
    if code != 0:
        print(f"fleet replay: the replayed fleet failed (exit {code}); see {out_dir}",
              file=sys.stderr)
        return 1
    if verdict.verdict == replay.IDENTICAL:
        print(f"fleet replay: IDENTICAL: {len(fresh)} messages match the recording byte for "
              f"byte (send times aside); replay run in {out_dir}", file=sys.stderr)
    else:
        print(f"fleet replay: EQUIVALENT: {len(fresh)} messages match in structure and every "
              "discrete field; floats within tolerance (largest deviations above; `--exact` "
              f"demands identical); replay run in {out_dir}", file=sys.stderr)
    return 0


__all__ = ["replay_command", "RunFailed"]
