"""A zygote: one fresh interpreter imports torch and builds the read-only world once, before
any Zenoh session exists, then forks the robots; each opens its own session after the fork.

Memory is what limits a fleet on one box: a robot started as a fresh interpreter holds its own
copy of torch's Python state and of its world (about 325 MB RSS). Forked from the zygote, a
robot shares those pages copy-on-write with every other robot (gc.freeze keeps the collector
from touching them) and holds privately only what it builds itself: its models, its Zenoh
session, its buffers (docs/benchmarks.md, "Scale on one box").

The zygote process itself is fleet/deploy/zygote_proc.py. The supervisor talks to it over its
stdin/stdout, one JSON object a line:
`{"spawn": CONFIG, "log": LOG, "env": {...}}` -> `{"pid": PID}`; and, whenever a robot
exits, `{"exit": PID, "code": CODE}` (negative: killed by that signal, as subprocess says).
The zygote holds no thread while it forks, never opens a session, dies with the supervisor
(PR_SET_PDEATHSIG) and its robots die with it. `fleet.deploy.launcher.spawn` starts the zygote
registered for a run (`serve`) on its first robot and forks through it (`serving`);
`shutdown_all` ends every zygote.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from agents.config import RobotConfig


class ZygoteChild:
    """The part of subprocess.Popen a RobotProcess uses, for a robot the zygote forked."""

    def __init__(self, zygote: Zygote, pid: int) -> None:
        self.zygote, self.pid = zygote, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.zygote.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        code = self.zygote.wait_exit(self.pid, timeout)
        if code is None:
            raise subprocess.TimeoutExpired(f"robot pid {self.pid}", timeout or 0)
        self.returncode = code
        return code

    def send_signal(self, sig: int) -> None:
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            pass


class Zygote:
    """The supervisor's handle on one zygote process (`python -m fleet.deploy.zygote_proc`)."""

    def __init__(self, spec: dict[str, Any], log_path: Path) -> None:
        self.spec = spec
        self.log_path = log_path
        self._lock = threading.Lock()  # one spawn at a time
        self._cv = threading.Condition()
        self._exits: dict[int, int] = {}
        self._answers: list[dict[str, Any]] = []
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready_s = 0.0

    def start(self, env: dict[str, str]) -> None:
        """Start the zygote process in `env` (fleet.deploy.launcher.robot_env: its robots'
        environment, which they inherit) and wait until it is ready to fork."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                # The robots it forks keep its command line: "agents.run" in it tells the run's
                # watchdog (fleet/run/watchdog.py) that they are robots of the fleet.
                [sys.executable, "-m", "fleet.deploy.zygote_proc", "--forks", "agents.run",
                 json.dumps(self.spec)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, env=env,
                start_new_session=True)
        threading.Thread(target=self._read, name="zygote-reader", daemon=True).start()
        first = self._answer(timeout=600)
        if first.get("ready") is not True:
            raise RuntimeError(f"the zygote did not start: {first} (log {self.log_path})")
        self.ready_s = time.monotonic() - t0

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self._cv:
                if "exit" in msg:
                    self._exits[int(msg["exit"])] = int(msg["code"])
                else:
                    self._answers.append(msg)
                self._cv.notify_all()
        with self._cv:  # the zygote is gone: so are its robots (they die with it)
            self._answers.append({"error": "the zygote exited"})
            self._cv.notify_all()

    def _answer(self, timeout: float) -> dict[str, Any]:
        with self._cv:
            if not self._cv.wait_for(lambda: self._answers, timeout):
                raise RuntimeError(f"no answer from the zygote within {timeout:g} s")
            return self._answers.pop(0)

    def fork(self, cfg_path: Path, log_path: Path, env: dict[str, str]) -> ZygoteChild:
        assert self.proc is not None and self.proc.stdin is not None
        with self._lock:
            line = json.dumps({"spawn": str(cfg_path), "log": str(log_path), "env": env})
            self.proc.stdin.write(line.encode() + b"\n")
            self.proc.stdin.flush()
            msg = self._answer(timeout=60)
        if "pid" not in msg:
            raise RuntimeError(f"the zygote could not fork a robot: {msg}")
        return ZygoteChild(self, int(msg["pid"]))

    def exit_code(self, pid: int) -> int | None:
        with self._cv:
            if pid in self._exits:
                return self._exits[pid]
        if self.proc is not None and self.proc.poll() is not None and not _alive(pid):
            return -signal.SIGKILL  # the zygote died before it could say
        return None

    def wait_exit(self, pid: int, timeout: float | None) -> int | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            code = self.exit_code(pid)
            if code is not None:
                return code
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            with self._cv:
                self._cv.wait(0.1 if left is None else min(0.1, left))

    def close(self, timeout_s: float = 10.0) -> None:
        """End the zygote (it reaps its robots, SIGKILLs what is left after a grace)."""
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            self.proc.wait(timeout=timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait(timeout=5)


_zygotes: dict[str, Zygote] = {}
_registry_lock = threading.Lock()


def serve(run_id: str, world: dict[str, Any], seed: int, dates: list[str],
          log_path: Path, strategy: str = "rr") -> Zygote:
    """Fork the peer robots of `run_id` from a zygote that prebuilt these sessions (and ran
    one exchange of `strategy`, so its lazy state is shared too)."""
    z = Zygote({"world": world, "seed": seed, "dates": dates, "strategy": strategy}, log_path)
    with _registry_lock:
        _zygotes[run_id] = z
    return z


def serving(cfg: RobotConfig) -> Zygote | None:
    """The zygote registered for this robot's run, if it forks robots of its role (peers)."""
    with _registry_lock:
        return _zygotes.get(cfg.run) if cfg.role == "peer" else None


def pid_of(run_id: str) -> int | None:
    """The pid of the zygote serving `run_id` (None: none, or not started)."""
    with _registry_lock:
        z = _zygotes.get(run_id)
    return z.proc.pid if z is not None and z.proc is not None else None


def shutdown_all() -> None:
    with _registry_lock:
        zs = list(_zygotes.values())
        _zygotes.clear()
    for z in zs:
        z.close()


def _alive(pid: int) -> bool:
    """Whether `pid` runs: a zombie (a robot whose zygote died before reaping it) does not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False
