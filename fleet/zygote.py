"""A zygote: one fresh interpreter imports torch and builds the read-only world once, before
any Zenoh session exists, then forks the robots; each opens its own session after the fork.

Memory is what limits a fleet on one box: a robot started as a fresh interpreter holds its own
copy of torch's Python state and of its world (about 325 MB RSS). Forked from the zygote, a
robot shares those pages copy-on-write with every other robot (gc.freeze keeps the collector
from touching them) and holds privately only what it builds itself: its models, its Zenoh
session, its buffers (docs/benchmarks.md, "Scale on one box").

The supervisor talks to the zygote over its stdin/stdout, one JSON object a line:
`{"spawn": CONFIG, "log": LOG, "env": {...}}` -> `{"pid": PID}`; and, whenever a robot
exits, `{"exit": PID, "code": CODE}` (negative: killed by that signal, as subprocess says).
The zygote holds no thread while it forks, never opens a session, dies with the supervisor
(PR_SET_PDEATHSIG) and its robots die with it. `fleet.launcher.spawn` forks through the
zygote registered for a run (`serve`); `shutdown_all` ends every zygote.
"""

from __future__ import annotations

import ctypes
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

PR_SET_PDEATHSIG = 1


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
    """The supervisor's handle on one zygote process (`python -m fleet.zygote SPEC`)."""

    def __init__(self, spec: dict[str, Any], log_path: Path) -> None:
        self.spec = spec
        self.log_path = log_path
        self._lock = threading.Lock()  # one spawn at a time
        self._cv = threading.Condition()
        self._exits: dict[int, int] = {}
        self._answers: list[dict[str, Any]] = []
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready_s = 0.0

    def start(self) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.monotonic()
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "fleet.zygote", json.dumps(self.spec)],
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


def fork(cfg: RobotConfig, robots_dir: Path,
         extra_env: dict[str, str] | None) -> tuple[ZygoteChild, Path] | None:
    """Launcher hook: fork this robot from its run's zygote (None: no zygote serves it)."""
    with _registry_lock:
        z = _zygotes.get(cfg.run) if cfg.role == "peer" else None
    if z is None:
        return None
    if z.proc is None:
        z.start()
    assert z.proc is not None
    cfg = cfg.model_copy(update={"parent_pid": z.proc.pid})  # it dies with the zygote
    cfg_path = robots_dir / f"{cfg.robot}.config.json"
    cfg_path.write_text(cfg.model_dump_json(indent=1))
    log_path = robots_dir / f"{cfg.robot}.log"
    return z.fork(cfg_path, log_path, dict(extra_env or {})), log_path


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
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# ----------------------------------------------------------------------- the zygote itself
def _say(msg: dict[str, Any]) -> None:
    os.write(1, (json.dumps(msg) + "\n").encode())  # unbuffered: a child inherits no buffer


def _child(req: dict[str, Any]) -> None:
    """In the forked robot: its own session and files, then the robot's normal entry."""
    code = 1
    try:
        os.setsid()
        for sig in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        log = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        os.close(null)
        os.environ.update(req.get("env") or {})
        from agents.run import main

        code = main([req["spawn"]])
    except BaseException:  # noqa: BLE001 - a forked robot must never return to the loop
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _reap(children: set[int]) -> None:
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        children.discard(pid)
        code = os.waitstatus_to_exitcode(status)
        _say({"exit": pid, "code": code})


def zygote_main(spec: dict[str, Any]) -> int:
    import gc
    import select

    parent = os.getppid()
    try:  # die with the supervisor; our robots die with us (agents.run)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except OSError:
        pass
    if os.getppid() != parent:
        return 3
    import torch
    import zenoh  # noqa: F401 - imported (its pages shared), no session before any fork

    import agents.peer  # noqa: F401 - the robot's code, imported once for every robot
    from agents.peer_world import prebuild

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    world = prebuild(spec["world"], int(spec["seed"]), spec["dates"])
    from agents.peer_exchange import warm_up
    from agents.peer_world import features

    warm_up(*features(world, spec["dates"][0]), world.num_classes, spec.get("strategy", "rr"))
    print(f"zygote: world of {len(spec['dates'])} sessions built in "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    gc.collect()
    gc.freeze()  # the collector must not write to the shared pages of every object
    _say({"ready": True})
    children: set[int] = set()
    buf = b""
    while True:
        ready, _, _ = select.select([0], [], [], 0.1)
        _reap(children)
        if not ready:
            continue
        chunk = os.read(0, 65536)
        if not chunk:
            break  # the supervisor closed our stdin: the run is over
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            req = json.loads(line)
            pid = os.fork()
            if pid == 0:
                _child(req)
            children.add(pid)
            _say({"pid": pid})
    deadline = time.monotonic() + 5.0
    while children and time.monotonic() < deadline:
        _reap(children)
        time.sleep(0.05)
    for pid in list(children):
        try:
            os.killpg(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    while children and time.monotonic() < deadline + 5.0:
        _reap(children)
        time.sleep(0.05)
    return 0


if __name__ == "__main__":
    sys.exit(zygote_main(json.loads(sys.argv[1])))
