"""The zygote process (fleet/deploy/zygote.py): imports torch, builds the world, runs one exchange,
freezes its heap, then forks a robot for every line the supervisor sends on its stdin.

`python -m fleet.deploy.zygote_proc --forks agents.run SPEC_JSON`: SPEC is {"world", "seed",
"dates", "strategy"}. It holds no thread while it forks, never opens a Zenoh session, dies
with the supervisor (PR_SET_PDEATHSIG) and its robots die with it (agents.run).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import time
from typing import Any

PR_SET_PDEATHSIG = 1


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
    sys.exit(zygote_main(json.loads(sys.argv[-1])))
