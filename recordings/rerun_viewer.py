"""Start a Rerun viewer process on loopback (a window, or headless for screenshots)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

LAVAPIPE_ICD = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json"  # Mesa's software Vulkan


def viewer_executable() -> str | None:
    """`rerun` on PATH, else the one installed next to the running interpreter (a venv's
    bin/ that is not on PATH, e.g. `/path/to/venv/bin/fleet up --rerun`)."""
    found = shutil.which("rerun")
    if found:
        return found
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.is_file() and os.access(beside, os.X_OK) else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def has_display() -> bool:
    """Whether a window can open here (Linux needs an X or Wayland display)."""
    if not sys.platform.startswith("linux"):
        return True
    return any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


class ViewerError(RuntimeError):
    """The viewer could not be started; the message says why, in one line."""


@dataclass
class Viewer:
    proc: subprocess.Popen
    port: int
    state_dir: str | None = None  # a headless viewer's own data folder, removed at stop

    @property
    def url(self) -> str:
        return f"rerun+http://127.0.0.1:{self.port}/proxy"

    def stop(self) -> None:
        """End the viewer and whatever it started (its own process group)."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, 15)
                self.proc.wait(10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(self.proc.pid, 9)
                self.proc.wait(10)
        if self.state_dir is not None:
            shutil.rmtree(self.state_dir, ignore_errors=True)


def start_viewer(*, headless: bool = False, window_size: str = "1600x1000",
                 wait_s: float = 20.0, log: Path | None = None) -> Viewer:
    """A viewer listening on 127.0.0.1 only; raises ViewerError if it does not come up."""
    exe = viewer_executable()
    if exe is None:
        raise ViewerError("no Rerun viewer found (no `rerun` on PATH or next to "
                          f"{Path(sys.executable).name})")
    if not headless and not has_display():
        raise ViewerError("no display to open the Rerun viewer on (DISPLAY is not set)")
    port = free_port()
    cmd = [exe, "--port", str(port), "--bind", "127.0.0.1", "--hide-welcome-screen"]
    env = {**os.environ, "RERUN_APP_ONLY": "true"}
    state_dir = None
    if headless:
        cmd += ["--headless", "--renderer", "vulkan", "--window-size", window_size]
        # Its own data folder: the viewer keeps each application's last layout there, and
        # a render must show a recording's default blueprint, not a layout left by the last.
        state_dir = tempfile.mkdtemp(prefix="rerun-headless-")
        env["XDG_DATA_HOME"] = state_dir
        if Path(LAVAPIPE_ICD).exists() and "VK_ICD_FILENAMES" not in env:
            env["VK_ICD_FILENAMES"] = LAVAPIPE_ICD
    out = open(log, "wb") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)
    viewer = Viewer(proc, port, state_dir)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            viewer.stop()  # removes its data folder
            raise ViewerError(f"the Rerun viewer exited with code {proc.returncode} at start")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return viewer
        except OSError:
            time.sleep(0.2)
    viewer.stop()
    raise ViewerError(f"the Rerun viewer did not listen on port {port} within {wait_s:g} s")
