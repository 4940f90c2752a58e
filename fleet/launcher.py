"""Spawn robot processes (fresh interpreters, or forked from a zygote that never opened a
Zenoh session: fleet/zygote.py) and stop them without orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.config import RobotConfig
from fleet import zygote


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


def spawn(cfg: RobotConfig, robots_dir: Path,
          extra_env: dict[str, str] | None = None) -> RobotProcess:
    """Start `python -m agents.run CONFIG` with its output in robots/<id>.log.

    `extra_env` carries what must not be written to disk, such as the fleet credential.
    """
    robots_dir.mkdir(parents=True, exist_ok=True)
    forked = zygote.fork(cfg, robots_dir, extra_env)  # a run may fork robots from a zygote
    if forked is not None:
        return RobotProcess(cfg, forked[0], forked[1])  # type: ignore[arg-type]
    cfg_path = robots_dir / f"{cfg.robot}.config.json"
    cfg_path.write_text(cfg.model_dump_json(indent=1))
    log_path = robots_dir / f"{cfg.robot}.log"
    env = dict(os.environ)
    # Each robot is one thread of compute; the machine's cores are shared by the fleet.
    env.update(PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env.update(extra_env or {})
    with open(log_path, "wb") as log:
        popen = subprocess.Popen(
            [sys.executable, "-m", "agents.run", str(cfg_path)],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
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
