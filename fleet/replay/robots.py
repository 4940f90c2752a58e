"""Replay every robot of a recording on its own, in this process, against its recorded inputs.

Each robot is rebuilt from the recorded scenario and seed exactly as `fleet up` builds it
(same config, same role code), then fed the requests it answered, in order, and handed the
replies it received (recordings.replay_script); what it sends is logged to
`<out>/robots/<id>.mcap` and merged into `<out>/fleet.mcap`. The supervisor is not re-run:
its recorded requests are the robots' inputs. One thread of compute per robot, as in a fleet.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.run import role_class
from bus_sim.replay_bus import ReplayBus, ReplayEnded
from bus_sim.world.threads import single_thread
from fleet.modes.select import planned_configs
from fleet.scenario import Scenario
from recordings.ledger import Ledger
from recordings.mcap_io import Recorded, iter_fleet, merge
from recordings.replay import Recording
from recordings.replay_script import Scripts

PROCESS_FAULTS = ("kill", "stop", "restart")


@dataclass
class RobotsReplay:
    """What the isolated replay did: the robots it ran, their fresh log, what went wrong."""

    out_dir: Path
    robots: list[str] = field(default_factory=list)
    inputs: int = 0  # recorded messages fed to the robots
    failures: dict[str, str] = field(default_factory=dict)  # robot -> what failed
    paired_by_order: bool = False
    seconds: float = 0.0

    def fresh(self) -> list[Recorded]:
        return list(iter_fleet(self.out_dir / "fleet.mcap"))


def unsupported(sc: Scenario) -> str | None:
    """Why a recording of this scenario cannot be replayed robot by robot (None: it can)."""
    if sc.mode == "living" and sc.living.events:
        return ("its living fleet kills or starts robots mid-run: what the others saw then "
                "depends on timing")
    kinds = sorted({f.kind for f in sc.faults if f.kind in PROCESS_FAULTS})
    if kinds:
        return (f"its scenario kills, stops or restarts robots ({', '.join(kinds)}): what a "
                "robot saw then depends on timing; replay it with --live")
    return None


def replay_robots(rec: Recording, sc: Scenario, out_dir: Path,
                  only: list[str] | None = None) -> RobotsReplay:
    """Run each planned robot (or `only` these) against its recorded inputs."""
    scripts = Scripts(rec.messages, rec.metadata_records)
    configs = {c.robot: c for c in planned_configs(sc, rec.run_id, out_dir)}
    recorded = set(scripts.robots())
    result = RobotsReplay(out_dir)
    robots_dir = out_dir / "robots"
    robots_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for robot, cfg in configs.items():
        if robot not in recorded or (only is not None and robot not in only):
            continue
        script = scripts.script(robot)
        result.robots.append(robot)
        result.inputs += len(script.inputs) + sum(
            r is not None for rs in script.answers.values() for r in rs)
        result.paired_by_order |= script.paired_by_order
        cfg = cfg.model_copy(update={"out_dir": str(robots_dir), "parent_pid": 0})
        bus = ReplayBus(rec.run_id, robot, Ledger(robot, rec.run_id, robots_dir), script)
        try:
            with single_thread(), open(robots_dir / f"{robot}.log", "w") as log, \
                    contextlib.redirect_stderr(log):  # its own log, as in a fleet run
                role_class(cfg.role)(cfg, bus).run()
        except ReplayEnded:
            pass  # its recording ends without a shutdown (the robot was killed)
        except Exception as e:  # noqa: BLE001 - a robot that fails is a finding, not a crash
            result.failures[robot] = f"{type(e).__name__}: {e}"[:500]
        finally:
            bus.close()
    merge(sorted(robots_dir.glob("*.mcap")), out_dir / "fleet.mcap",
          {"fleet": dict(rec.metadata), "replay": {"mode": "robots", "of": rec.run_id}})
    result.seconds = time.perf_counter() - t0
    return result
