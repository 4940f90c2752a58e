"""`fleet merge RUN`: assemble a run folder whose supervisor died (SIGKILL, power, full disk).

Every robot keeps its own MCAP log and ledger in `RUN/robots/`, and the supervisor logs each of
its messages as its own chunk; what the supervisor did not live to do is done here: the logs
are merged into `fleet.mcap` (gaps named in its `gaps` metadata record), the stage reports the
robots sent are read back from their logs, and `results.json` is written with status "killed"
(no results.json was written) and the list of gaps. A results.json already there (its
fleet.mcap moved aside or truncated) is kept: the merge's results go to results.merged.json.
Exit 0 assembled; 2 refused (not a run folder, a fleet still using it, or nothing to
assemble); 1 the files could not be written.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from agents.config import RobotConfig
from fleet import scenario as scenario_mod
from fleet.deploy.pids import robot_pids
from fleet.run import folder as run_folder
from fleet.run.context import EXIT_FAILED, EXIT_INVALID, EXIT_OK, SUPERVISOR
from fleet.run.results import ResultsNotWritten, write_results
from fleet.view.terminal import Progress
from protocol import keys
from protocol import live as lv
from protocol.envelope import ProtocolError, decode
from recordings.files import InputFileError, MiB, read_capped, short
from recordings.mcap_io import Recorded, iter_fleet, read_messages


@dataclass
class RecordedRobot:
    """A robot known only from its files (stands in for a launcher.RobotProcess)."""

    cfg: RobotConfig
    log_path: Path
    pid: int | None = None

    @property
    def id(self) -> str:
        return self.cfg.robot

    def exit_code(self) -> int | None:
        return None  # it was not our child: how it ended is not known


class _Silent(Progress):
    """The reports are filed, not shown (no progress bar for a run that is over)."""

    def stage_done(self, row: dict[str, object]) -> None:
        pass

    def advance(self, **counts: int) -> None:
        pass


def _say(message: object) -> None:
    for line in str(message).splitlines():
        print(f"fleet merge: {line}", file=sys.stderr)


def merge_command(run: Path) -> int:
    name = short(str(run))
    if not run.is_dir() or not (run / "scenario.toml").is_file() \
            or not (run / "robots").is_dir():
        why = ("does not exist" if not run.exists() else "is a file, not a folder"
               if not run.is_dir() else "is not a run folder (no scenario.toml and robots/)")
        _say(f"{name} {why}")
        return EXIT_INVALID
    try:
        folder = run_folder.lock(run, "run folder")
    except run_folder.FolderError as e:
        _say(e)
        return EXIT_INVALID
    try:
        return _merge(run)
    finally:
        folder.release()


def _assembled(run: Path) -> str | None:
    """The status of an already assembled run (results.json and a readable fleet.mcap)."""
    try:
        status = json.loads(read_capped(run / "results.json", 64 * MiB, "results")).get("status")
        for _ in iter_fleet(run / "fleet.mcap"):
            pass
    except (OSError, ValueError, AttributeError):
        return None
    return str(status)


def _merge(run: Path) -> int:
    name = short(str(run))
    robots_dir = run / "robots"
    done = _assembled(run)
    if done is not None:
        _say(f"{name} is assembled already (status {short(done, 40)}): nothing to merge")
        return EXIT_INVALID
    try:
        sc, text = scenario_mod.load(run / "scenario.toml")
        robots = _robots(robots_dir)
    except (scenario_mod.ScenarioError, ValueError) as e:
        _say(e)
        return EXIT_INVALID
    if not robots:
        _say(f"{name}: no robot configs in robots/: the run never started a robot")
        return EXIT_INVALID
    running = sorted(robot_pids(robots_dir).values())
    if running:
        _say(f"robots of this run are still running (pids {', '.join(map(str, running))}); "
             "wait until they are gone (the run's watchdog stops them) and merge again")
        return EXIT_INVALID
    return _assemble(run, sc, text, robots)


def _robots(robots_dir: Path) -> list[RecordedRobot]:
    out = []
    for path in sorted(robots_dir.glob("*.config.json")):
        try:
            cfg = RobotConfig.model_validate_json(read_capped(path, MiB, "robot config"))
        except (InputFileError, ValueError) as e:
            raise ValueError(f"{short(str(path))}: not a robot config: {short(str(e), 200)}") \
                from None
        out.append(RecordedRobot(cfg, robots_dir / f"{cfg.robot}.log"))
    if len({r.cfg.run for r in out}) > 1:
        raise ValueError(f"{robots_dir} holds robots of several runs")
    return out


def _assemble(run: Path, sc: scenario_mod.Scenario, text: str,
              robots: list[RecordedRobot]) -> int:
    from fleet.modes.select import make_mode
    from fleet.run.lifecycle import FleetRun

    fleet_run = FleetRun(sc, text, run, make_mode(sc), run_id=robots[0].cfg.run,
                         progress=_Silent(quiet=True))
    st = fleet_run.state
    st.status = _previous_status(run) or "killed"
    st.robots = robots  # type: ignore[assignment] - RecordedRobot is duck-typed
    if sc.mode == "dsi":
        fleet_run.mode.groups(fleet_run)  # the DSI plan, where the reports are filed
    gaps = _read_back(fleet_run, robots)

    def sections() -> dict[str, object]:
        extra: dict[str, object] = {"assembled_by": "fleet merge", "gaps": gaps}
        try:
            extra.update(fleet_run.mode.sections(fleet_run))
        except Exception as e:  # noqa: BLE001 - a killed run's reports may not add up
            gaps.append(f"mode results not computed: {type(e).__name__}: {short(str(e), 200)}")
        return extra

    # A results.json the run's supervisor wrote holds more than the logs can give back (its
    # timeline, its encounters): it is never replaced; the merge's own goes beside it.
    name = "results.merged.json" if _previous_status(run) is not None else "results.json"
    try:
        results = write_results(sc, text, st, sections, name=name)
    except ResultsNotWritten as e:
        _say(f"{e}; fleet.mcap: {e.results['mcap']}")
        return EXIT_FAILED
    mcap = results["mcap"]
    assert isinstance(mcap, dict)
    if mcap["path"] is None:
        _say(f"fleet.mcap not written: {mcap.get('error')}")
        return EXIT_FAILED
    _say(f"{name_of(run)}: status {st.status}; fleet.mcap {mcap['messages']} messages, "
         f"{len(st.stages)} stage reports, {len(gaps)} gaps")
    if name != "results.json":
        _say(f"results.json kept as the run wrote it; what the logs give is in {name}")
    for g in gaps:
        _say(f"gap: {g}")
    return EXIT_OK


def name_of(run: Path) -> str:
    return short(str(run))


def _previous_status(run: Path) -> str | None:
    """A results.json written without its fleet.mcap (full disk) keeps its status."""
    try:
        return str(json.loads(read_capped(run / "results.json", 64 * MiB, "results"))["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _read_back(fleet_run, robots: list[RecordedRobot]) -> list[str]:
    """File the robots' replies to the supervisor (stage reports, ...) as the live run did;
    return the gaps: logs that ended early, robots that left no ledger."""
    robots_dir = fleet_run.robots_dir
    gaps: list[str] = []
    replies: list[Recorded] = []
    for part in sorted(robots_dir.glob("*.mcap")):
        try:
            msgs, meta, complete = read_messages(part)
        except InputFileError as e:
            gaps.append(f"{part.stem}: log unreadable: {e}")
            continue
        if not complete:
            gaps.append(f"{part.stem}: log ended early; its last chunk is lost")
        pid = meta.get("robot", {}).get("pid", "")
        for r in robots:
            if r.id == part.stem and pid.isdigit():
                r.pid = int(pid)
        replies += msgs
    for who in sorted({r.id for r in robots} | {p.stem for p in robots_dir.glob("*.mcap")}):
        if not (robots_dir / f"{who}.ledger.json").is_file():
            gaps.append(f"{who}: no ledger (it did not finish its logs)")
    for rec in sorted(replies, key=lambda x: x.log_time):
        try:
            env, body = decode(rec.data, max_bytes=max(len(rec.data), 1))
        except ProtocolError:
            continue
        living_report = env.dst == keys.EVERYONE and env.kind == lv.STATUS  # the clock's book
        if living_report or (env.dst.startswith(SUPERVISOR)
                             and not env.src.startswith(SUPERVISOR)):
            try:
                fleet_run.mode.record(fleet_run, env.src, body)
            except Exception as e:  # noqa: BLE001 - one unreadable report is one gap
                gaps.append(f"{env.src}#{env.seq}: report not filed: {type(e).__name__}")
    return gaps
