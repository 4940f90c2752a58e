"""Entry point of one robot process: `python -m agents.run CONFIG.json`."""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import sys
import traceback
from types import FrameType

import mcap

import recordings.ledger
import recordings.mcap_io
from agents.config import RobotConfig
from agents.robot import IdInUse
from bus_sim.identity import own_credentials
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_mesh import client_config
from recordings.ledger import Ledger

PR_SET_PDEATHSIG = 1


class Terminated(BaseException):
    """Raised on SIGTERM/SIGINT so `finally` blocks close the bus and finish the logs.

    A BaseException, like KeyboardInterrupt: no `except Exception` on the way (a request
    handler's, say, which answers errors instead of dying) can swallow a termination.
    """


def _lifetime(cfg: RobotConfig) -> None:
    """A service robot (`fleet robot`) lives on its own; any other dies with its supervisor."""
    if cfg.service:
        return
    if cfg.parent_pid and os.getppid() != cfg.parent_pid:
        print(f"{cfg.robot}: its supervisor (pid {cfg.parent_pid}) is gone, so it does not "
              "start; a robot that serves on its own has \"service\": true in its config "
              "(`fleet robot` starts one)", file=sys.stderr)
        sys.exit(3)
    _die_with_parent(cfg.parent_pid)


def _die_with_parent(parent_pid: int) -> None:
    # If the supervisor dies (even by SIGKILL) the kernel sends us SIGTERM: no orphans. A
    # SIGSTOPped robot cannot act on it; the run's watchdog (fleet/run/watchdog.py) continues it.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass
    if parent_pid and os.getppid() != parent_pid:
        sys.exit(3)  # the parent is already gone


# Code that must not be cut in the middle: an MCAP chunk or a ledger count half written
# would leave a log that its own finish() cannot complete.
_LOG_CODE = (os.path.dirname(mcap.__file__), recordings.ledger.__file__,
             recordings.mcap_io.__file__)


def _writing_log(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith(_LOG_CODE):
            return True
        frame = frame.f_back
    return False


class _Termination:
    """The first SIGTERM/SIGINT raises Terminated (deferred by a few ms while a log is being
    written); later ones are ignored, so the `finally` that finishes the logs is never cut."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self.raised = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.raised:
            return
        if signum != signal.SIGALRM:
            self.signal_name = self.signal_name or signal.Signals(signum).name
        if self.signal_name is None:
            return
        if _writing_log(frame):
            signal.setitimer(signal.ITIMER_REAL, 0.005)  # look again in 5 ms
            return
        self.raised = True
        raise Terminated(self.signal_name)


_on_signal = _Termination()


ROLES = {"student": "agents.student:StudentRobot", "teacher": "agents.teacher:TeacherRobot",
         "dsi": "agents.dsi_node:DsiNodeRobot", "aggregator": "agents.aggregator:AggregatorRobot",
         "peer": "agents.peer:PeerRobot"}


def role_class(role: str) -> type:
    """The Robot subclass implementing `role` (imported only in the process that needs it)."""
    module, name = ROLES[role].split(":")
    return getattr(importlib.import_module(module), name)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m agents.run CONFIG.json", file=sys.stderr)
        return 2
    cfg = RobotConfig.load(argv[0])
    _lifetime(cfg)
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGALRM):
        signal.signal(sig, _on_signal)
    bus = None
    ledger = Ledger(cfg.robot, cfg.run, cfg.out_dir)
    try:
        Role = role_class(cfg.role)  # imports torch: seconds, in which a Ctrl-C may come
        bus = ZenohBus(cfg.run, cfg.robot, ledger,
                       config=client_config(cfg.hub, own_credentials(cfg.robot),
                                            tls_ca=cfg.tls_ca))
        Role(cfg, bus).run()
        return 0
    except IdInUse as e:
        print(f"{cfg.robot}: refused: {e}", file=sys.stderr)
        return 2
    except Terminated as e:
        print(f"{cfg.robot}: terminated by {e}", file=sys.stderr)
        return 143
    except Exception:
        traceback.print_exc()
        return 1
    finally:
        _on_signal.raised = True  # from here on, signals are ignored: the logs get finished
        signal.setitimer(signal.ITIMER_REAL, 0)
        if bus is not None:
            bus.close()  # also closes the ledger
        else:
            ledger.close()


def _leave(code: int) -> None:
    """Exit at once once the logs are finished: the interpreter's own finalization, with
    zenoh's runtime threads still around, was seen to hang past the supervisor's grace period
    (1 Ctrl-C in 6 here), turning a clean exit into a SIGKILL."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    try:
        exit_code = main()
    except SystemExit as e:  # _die_with_parent, usage
        exit_code = e.code if isinstance(e.code, int) else 1
    except BaseException:  # noqa: BLE001 - e.g. a full disk while finishing the logs
        traceback.print_exc()
        exit_code = 1
    _leave(exit_code)
