"""A run's watchdog: when the supervisor dies, it stops the run's robots, stopped ones too.

A parent-death signal cannot act on a SIGSTOPped robot (the signal stays pending), and a
robot may outlive a supervisor killed with SIGKILL. The watchdog is a tiny process (no torch,
no zenoh) in its own session, so a Ctrl-C on the terminal does not reach it; the supervisor
hands it each robot's pid on a pipe. When the pipe ends without "done" (or the supervisor's
pidfd says it exited), it sends every live robot SIGTERM then SIGCONT (so a stopped one wakes
up, handles the SIGTERM and finishes its logs), waits the shutdown grace, and SIGKILLs what is
left. Robots are tracked by pidfd, so a reused pid is never signalled.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path


class Watchdog:
    """The supervisor's handle on its watchdog process."""

    def __init__(self, grace_s: float, log_path: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fleet.run.watchdog", f"{grace_s:g}", str(log_path)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)

    def watch(self, pid: int) -> None:
        self._send(f"{pid}\n")

    def close(self) -> None:
        """The run ended in order: the watchdog leaves without touching anything."""
        self._send("done\n")
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def _send(self, line: str) -> None:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write(line.encode())
            self.proc.stdin.flush()
        except (OSError, ValueError):
            pass  # the watchdog is gone; PR_SET_PDEATHSIG remains


def _pidfd(pid: int) -> int | None:
    """A pidfd of robot `pid` (None if it is gone or not a robot of a fleet)."""
    try:
        fd = os.pidfd_open(pid)  # pins the process: its pid cannot be reused from here on
    except OSError:
        return None
    # Right after the supervisor's Popen returns, the robot may still be inside execve, its
    # new command line not yet set (it reads empty): look again for a moment.
    deadline = time.monotonic() + 2.0
    cmdline = b""
    while not cmdline and time.monotonic() < deadline and not _exited(fd):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            break
        if not cmdline:
            time.sleep(0.005)
    if b"agents.run" not in cmdline:  # only ever a robot of a fleet
        os.close(fd)
        return None
    return fd


def _exited(fd: int) -> bool:
    p = select.poll()
    p.register(fd, select.POLLIN)
    return bool(p.poll(0))


def _signal_all(robots: dict[int, int], sig: int) -> None:
    for pid, fd in robots.items():
        if not _exited(fd):  # a live pidfd pins the pid: killpg cannot hit another process
            try:
                os.killpg(pid, sig)  # each robot leads its own process group
            except OSError:
                pass


def _wait(robots: dict[int, int], timeout_s: float) -> dict[int, int]:
    deadline = time.monotonic() + timeout_s
    live = dict(robots)
    while live and time.monotonic() < deadline:
        live = {pid: fd for pid, fd in live.items() if not _exited(fd)}
        time.sleep(0.05)
    return live


def stop_robots(robots: dict[int, int], grace_s: float, log) -> None:
    """SIGTERM + SIGCONT every live robot, SIGKILL what is left after `grace_s`."""
    live = {pid: fd for pid, fd in robots.items() if not _exited(fd)}
    log(f"supervisor gone: SIGTERM + SIGCONT to robots {sorted(live)}")
    _signal_all(live, signal.SIGTERM)
    _signal_all(live, signal.SIGCONT)
    left = _wait(live, grace_s)
    if left:
        log(f"still running after {grace_s:g} s: SIGKILL to {sorted(left)}")
        _signal_all(left, signal.SIGKILL)
        left = _wait(left, 5.0)
    log("every robot has exited" if not left else f"could not stop {sorted(left)}")


def main(argv: list[str]) -> int:
    grace_s, log_path = float(argv[0]), Path(argv[1])
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def log(text: str) -> None:
        with open(log_path, "a") as fh:
            fh.write(f"[{time.strftime('%H:%M:%S')}] watchdog: {text}\n")

    robots: dict[int, int] = {}
    try:
        parent = os.pidfd_open(os.getppid())
    except OSError:
        parent = None
    poller = select.poll()
    poller.register(0, select.POLLIN | select.POLLHUP)
    if parent is not None:
        poller.register(parent, select.POLLIN)
    buf = b""
    while True:
        events = dict(poller.poll())
        if parent is not None and parent in events:
            break
        chunk = os.read(0, 4096) if 0 in events else b""
        if not chunk:
            break  # the pipe ended: the supervisor is gone
        buf += chunk
        *lines, buf = buf.split(b"\n")
        for line in lines:
            if line.strip() == b"done":
                return 0
            if line.strip().isdigit():
                fd = _pidfd(int(line))
                if fd is not None:
                    robots[int(line)] = fd
    # A "done" may have raced with the pidfd: read what is left before acting.
    try:
        os.set_blocking(0, False)
        if b"done" in buf + os.read(0, 65536):
            return 0
    except OSError:
        pass
    stop_robots(robots, grace_s, log)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
