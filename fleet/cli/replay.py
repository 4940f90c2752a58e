"""`fleet replay RUN.mcap`: rebuild the fleet from a recording and judge what it sends.

By default every robot is replayed on its own against its recorded inputs (fleet.replay.robots):
each is judged on its own outputs, so float noise in one robot cannot cascade into another.
`--live` instead starts the whole fleet as processes over Zenoh and re-sends the supervisor's
recorded requests: it also exercises the transport, but lets differences travel between robots.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from bus_sim.zenoh_bus import ZenohBus
from fleet import scenario as scenario_mod
from fleet.cli.up import up
from fleet.run import folder as run_folder
from fleet.run.context import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_INVALID, Group
from fleet.run.lifecycle import FleetRun
from fleet.run.results import package_version
from fleet.scenario import conditions as conditions_mod
from fleet.scenario.plugins import missing as plugins_missing
from protocol import keys
from recordings import replay
from recordings.files import short
from recordings.fingerprint import differences, fingerprint_id, numeric_fingerprint
from recordings.fleet_file import recording_path
from recordings.mcap_io import Recorded, iter_fleet


def _say(message: object) -> None:
    for line in str(message).splitlines():
        print(f"fleet replay: {line}", file=sys.stderr)


def replay_command(path: str, out: str | None, quiet: bool, exact: bool = False,
                   live: bool = False) -> int:
    """Exit 0 identical/equivalent, 1 diverged or the replayed fleet failed, 2 when the
    recording cannot be read or replayed (one line per problem, no traceback)."""
    try:
        path = str(recording_path(path))  # a run folder names its fleet.mcap
        rec = replay.load(path)
        lacking, notes = plugins_missing(rec.metadata.get("plugins"))
        if lacking:  # named before the scenario's own check would refuse their names
            for line in lacking:
                _say(f"{short(path)}: cannot replay: {line}")
            return EXIT_INVALID
        for line in notes:
            _say(line)
        sc = scenario_mod.parse(rec.scenario_text, f"{short(path)} (recorded scenario)")
        keys.check_id(rec.run_id, "recorded run id")
    except OSError as e:
        _say(f"{short(path)}: cannot read: {e.strerror}")
        return EXIT_INVALID
    except ValueError as e:  # not a recording, unreadable, or its scenario is invalid
        _say(short(str(e), 2000))
        return EXIT_INVALID
    out_dir = Path(out) if out else Path(tempfile.mkdtemp(prefix="fleet-replay-"))
    try:  # refused before anything is said or run (a live replay claims it again)
        run_folder.claim(out_dir).release()
    except run_folder.FolderError as e:
        _say(e)
        return EXIT_INVALID
    if rec.metadata.get("version") != package_version():
        _say(f"note: recorded with version {short(rec.metadata.get('version'), 40)}, "
             f"replaying with {package_version()}")
    _say_fingerprints(rec)
    if sc.mode == "living" and (live or _why_not_robots(sc)):
        # A living fleet's robots interleave what they answer with what they publish as
        # their inputs arrive: only robot by robot (on the recorded order) is reproducible.
        why = _why_not_robots(sc)
        _say("a living fleet (mode 'fleet') replays robot by robot only"
             + (f"; this one cannot: {why}" if why else ""))
        return EXIT_INVALID
    if not live:
        from fleet.replay.robots import unsupported

        why = unsupported(sc)
        if why is None:
            return _robots(rec, sc, out_dir, exact)
        _say(f"not robot by robot: {why}")
    return _live(rec, sc, out_dir, quiet, exact, path)


def _why_not_robots(sc: scenario_mod.Scenario) -> str | None:
    from fleet.replay.robots import unsupported

    return unsupported(sc)


def _say_fingerprints(rec: replay.Recording) -> None:
    """Where the recording's numbers came from, against this machine (what to expect)."""
    here = numeric_fingerprint()
    try:
        there = json.loads(rec.metadata["fingerprint"])
    except (KeyError, ValueError):
        print("fleet replay: the recording has no numeric fingerprint (recorded before they "
              "were kept): expect equivalent, not identical", file=sys.stderr)
        return
    diff = differences(there, here) if isinstance(there, dict) else ["unreadable"]
    if not diff:
        print(f"fleet replay: same numeric fingerprint {fingerprint_id(here)} as the "
              "recording: expect identical", file=sys.stderr)
        return
    print(f"fleet replay: numeric fingerprint {fingerprint_id(here)} differs from the "
          f"recording's {fingerprint_id(there)} ({'; '.join(diff)[:400]}): expect equivalent",
          file=sys.stderr)


def _robots(rec: replay.Recording, sc: scenario_mod.Scenario, out_dir: Path,
            exact: bool) -> int:
    from fleet.replay.robots import replay_robots

    try:
        folder = run_folder.claim(out_dir)
    except run_folder.FolderError as e:
        _say(e)
        return EXIT_INVALID
    try:
        res = replay_robots(rec, sc, out_dir)
    except ValueError as e:
        _say(f"cannot replay robot by robot: {short(str(e), 500)}")
        return EXIT_INVALID
    except OSError as e:
        _say(f"replay run in {out_dir} failed: {e.strerror}")
        return EXIT_FAILED
    finally:
        folder.release()
    mine = set(res.robots)
    recorded = [r for r in rec.messages if _src(r) in mine]
    verdict = replay.compare(recorded, res.fresh(), exact=exact)
    print(f"fleet replay: {len(res.robots)} robots replayed one by one against their recorded "
          f"inputs ({res.inputs} recorded messages fed, {len(rec.messages) - len(recorded)} "
          f"supervisor messages among them) in {res.seconds:.1f} s"
          + ("; requests paired with replies by order (recording without exchange records)"
             if res.paired_by_order else ""), file=sys.stderr)
    for robot, what in res.failures.items():
        print(f"fleet replay: {robot} failed: {what}", file=sys.stderr)
    return _verdict(verdict, len(recorded), out_dir, failed=bool(res.failures))


def _live(rec: replay.Recording, sc: scenario_mod.Scenario, out_dir: Path, quiet: bool,
          exact: bool, path: str) -> int:
    def resend(run: FleetRun, bus: ZenohBus, group: Group) -> None:
        # Each supervisor identity's recorded requests, verbatim, in its own send order.
        for r in rec.requests_from(bus.robot):
            reply = run.request_raw(bus, r.topic, r.data, sc.timeouts.stage_s)
            run.mode.record(run, keys.parse(r.topic)[1], reply)
        run.wait_exit(group.procs)

    code = up(sc, rec.scenario_text, out_dir, run_id=rec.run_id, quiet=quiet, driver=resend,
              only=recorded_conditions(rec), command=f"fleet replay {short(path)}")
    if code in (EXIT_INVALID, EXIT_INTERRUPTED) or not (out_dir / "fleet.mcap").is_file():
        return code or EXIT_FAILED  # refused, interrupted, or no recording to judge
    verdict = replay.compare(rec.messages, list(iter_fleet(out_dir / "fleet.mcap")),
                             exact=exact)
    return _verdict(verdict, len(rec.messages), out_dir, failed=code != 0)


def recorded_conditions(rec: replay.Recording) -> list[conditions_mod.Condition] | None:
    """The CCL conditions the recorded run drove (all of the scenario's if not recorded)."""
    try:
        return [conditions_mod.Condition(**c) for c in json.loads(rec.metadata["conditions"])]
    except (KeyError, TypeError, ValueError):
        return None


def _src(r: Recorded) -> str:
    return replay.envelope_src(r)


def _verdict(verdict: replay.Verdict, recorded: int, out_dir: Path, *, failed: bool) -> int:
    print(f"fleet replay: {verdict.summary()}", file=sys.stderr)
    if verdict.verdict == replay.DIVERGED:
        print(f"fleet replay: DIVERGED ({recorded} recorded messages judged); replay run in "
              f"{out_dir}", file=sys.stderr)
        return 1
    if failed:
        print(f"fleet replay: the replayed fleet failed; see {out_dir}", file=sys.stderr)
        return 1
    if verdict.verdict == replay.IDENTICAL:
        print(f"fleet replay: IDENTICAL: {recorded} messages match the recording byte for "
              f"byte (send times aside); replay run in {out_dir}", file=sys.stderr)
    else:
        print(f"fleet replay: EQUIVALENT: {recorded} messages match in structure and every "
              "discrete field; floats within tolerance (largest deviations above; `--exact` "
              f"demands identical); replay run in {out_dir}", file=sys.stderr)
    return 0
