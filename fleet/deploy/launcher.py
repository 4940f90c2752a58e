"""Spawn robot processes (fresh interpreters, or forked from a zygote that never opened a
Zenoh session: fleet/deploy/zygote.py) and stop them without orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.config import RobotConfig
from bus_sim.identity import CREDENTIAL_ENV, SECRET_ENV
from fleet.deploy import zygote
from fleet.deploy.pids import CONFIG_SUFFIX
from fleet.scenario import Scenario

# Thread pools of the numeric libraries a robot imports (OpenMP: torch; MKL: numpy, scipy).
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass
class RobotProcess:
    cfg: RobotConfig
    popen: subprocess.Popen[bytes]
    log_path: Path
    started: float = field(default_factory=time.monotonic)
    stopped: bool = False  # True once the supervisor signalled it (its exit is no crash)

    @property
    def id(self) -> str:
        return self.cfg.robot

    @property
    def pid(self) -> int:
        return self.popen.pid

    def exit_code(self) -> int | None:
        return self.popen.poll()

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def robot_config(sc: Scenario, run_id: str, robots_dir: Path, hub: str, robot: str, role: str,
                 index: int, session: str, *, scenario: int = 0,
                 params: dict[str, Any] | None = None) -> RobotConfig:
    """A robot's config in run `run_id` of `sc` (hub, seed, world and learning of the
    scenario): the one place a robot's config is written. `hub` is empty while planning."""
    return RobotConfig(run=run_id, robot=robot, role=role, index=index, hub=hub,
                       out_dir=str(robots_dir), seed=sc.seed, session=session,
                       world=sc.world.model_dump(mode="json"), learning=sc.learning,
                       timeouts=sc.timeouts, parent_pid=os.getpid(), scenario=scenario,
                       params=params or {})


def exit_text(code: int | None) -> str:
    """`-9` -> `-9 (SIGKILL)`: how a robot process ended."""
    if code is None or code >= 0:
        return str(code)
    try:
        return f"{code} ({signal.Signals(-code).name})"
    except ValueError:
        return str(code)


def robot_env(extra_env: dict[str, str] | None = None, *,
              keep_threads: bool = False) -> dict[str, str]:
    """The environment a robot (or a zygote, whose forks inherit it) starts in: this process's
    own less the fleet secret and any credential (a robot holds only its own, given in
    `extra_env`: what must not be written to disk), unbuffered output, one thread of compute.

    One thread: a fleet's robots share the machine's cores, so a supervisor forces it whatever
    its own environment says. `keep_threads`: a `fleet robot` service serves on a host of its
    own, so an operator's thread settings are kept and one thread is only the default. (A robot
    forked from a zygote gets no thread settings of its own: its libraries started in the
    zygote, which got them here.)
    """
    env = {k: v for k, v in os.environ.items() if k not in (SECRET_ENV, CREDENTIAL_ENV)}
    env["PYTHONUNBUFFERED"] = "1"
    # glibc gives each thread that allocates its own heap arena (up to 8 per core); a robot's
    # Zenoh, torch and bus threads each fragment theirs, and a long run's PSS crept up with
    # them. Two arenas kept a 4-virtual-hour gossip fleet8 flat: +4.6 % over the last three
    # quarters against +6.5 % (docs/fleet.md, "Memory over days"). An operator's value wins.
    env.setdefault("MALLOC_ARENA_MAX", "2")
    for var in THREAD_VARS:
        if keep_threads:
            env.setdefault(var, "1")
        else:
            env[var] = "1"
    env.update(extra_env or {})
    return env


def write_config(cfg: RobotConfig, robots_dir: Path) -> Path:
    """Write the robot's config where `agents.run` reads it, robots/<id>.config.json (its
    command line names it: fleet.deploy.pids finds the robot processes of a folder by it)."""
    robots_dir.mkdir(parents=True, exist_ok=True)
    path = robots_dir / f"{cfg.robot}{CONFIG_SUFFIX}"
    path.write_text(cfg.model_dump_json(indent=1))
    return path


def spawn(cfg: RobotConfig, robots_dir: Path,
          extra_env: dict[str, str] | None = None) -> RobotProcess:
    """Start `python -m agents.run CONFIG` with its output in robots/<id>.log: forked from the
    run's zygote if one serves the robot (fleet.deploy.zygote.serving), else a fresh interpreter.

    `extra_env` carries what must not be written to disk: the robot's own credential.
    """
    robots_dir.mkdir(parents=True, exist_ok=True)
    log_path = robots_dir / f"{cfg.robot}.log"
    z = zygote.serving(cfg)
    if z is not None:
        if z.proc is None:
            z.start(robot_env())
        assert z.proc is not None
        # It dies with the zygote, its parent; it gets only `extra_env`, in the zygote's env.
        cfg_path = write_config(cfg.model_copy(update={"parent_pid": z.proc.pid}), robots_dir)
        child = z.fork(cfg_path, log_path, dict(extra_env or {}))
        return RobotProcess(cfg, child, log_path)  # type: ignore[arg-type]
    cfg_path = write_config(cfg, robots_dir)
    with open(log_path, "wb") as log:
        popen = subprocess.Popen(
            [sys.executable, "-m", "agents.run", str(cfg_path)],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            env=robot_env(extra_env),
            # Own session: a terminal's Ctrl-C reaches only the supervisor, which then stops
            # the robots in order (they also die with the supervisor, see agents.run).
            start_new_session=True,
        )
    return RobotProcess(cfg, popen, log_path)


def stop_all(procs: list[RobotProcess], grace_s: float) -> None:
    """SIGTERM every live robot, wait up to `grace_s`, then SIGKILL what is left.

    SIGCONT follows the SIGTERM: a SIGSTOPped robot (a `stop` fault) would otherwise keep its
    SIGTERM pending until the SIGKILL, and lose its ledger and the end of its log."""
    for p in procs:
        if p.popen.poll() is None:
            p.stopped = True
            _signal(p, signal.SIGTERM)
            _signal(p, signal.SIGCONT)
    deadline = time.monotonic() + grace_s
    for p in procs:
        remaining = deadline - time.monotonic()
        try:
            p.popen.wait(timeout=max(0.0, remaining))
        except subprocess.TimeoutExpired:
            _signal(p, signal.SIGKILL)
    for p in procs:
        try:
            p.popen.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
    zygote.shutdown_all()


def wait_all(procs: list[RobotProcess], timeout_s: float) -> bool:
    """Wait for every robot to exit on its own; True if all did within the timeout."""
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            return False
    return True


def _signal(p: RobotProcess, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)  # the robot leads its own process group
    except ProcessLookupError:
        pass
    except PermissionError:
        p.popen.send_signal(sig)
