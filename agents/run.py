"""Entry point of one robot process: `python -m agents.run CONFIG.json`."""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import sys
import traceback
from types import FrameType

from agents.config import RobotConfig
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import Credentials
from recordings.ledger import Ledger

PR_SET_PDEATHSIG = 1


class Terminated(Exception):
    """Raised on SIGTERM/SIGINT so `finally` blocks close the bus and finish the logs."""


def _die_with_parent(parent_pid: int) -> None:
    # If the supervisor dies (even by SIGKILL) the kernel sends us SIGTERM: no orphans.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass
    if parent_pid and os.getppid() != parent_pid:
        sys.exit(3)  # the parent is already gone


def _on_signal(signum: int, frame: FrameType | None) -> None:
    raise Terminated(signal.Signals(signum).name)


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
    _die_with_parent(cfg.parent_pid)
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    Role = role_class(cfg.role)
    bus = None
    ledger = Ledger(cfg.robot, cfg.run, cfg.out_dir)
    try:
        bus = ZenohBus(cfg.run, cfg.robot, ledger, hub=cfg.hub,
                       credentials=Credentials.from_env())
        Role(cfg, bus).run()
        return 0
    except Terminated as e:
        print(f"{cfg.robot}: terminated by {e}", file=sys.stderr)
        return 143
    except Exception:
        traceback.print_exc()
        return 1
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if bus is not None:
            bus.close()  # also closes the ledger
        else:
            ledger.close()


if __name__ == "__main__":
    sys.exit(main())
