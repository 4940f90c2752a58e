"""The run's signal handling and its view of which robots are alive."""

from __future__ import annotations

import signal
import threading
from types import FrameType

from fleet.run_types import Interrupted


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signal.Signals(signum).name)


class Signals:
    """SIGINT/SIGTERM raise Interrupted while armed; ignored while the logs are finished."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.old = {s: signal.signal(s, _raise_interrupted) for s in self.SIGNALS}

    def arm(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, _raise_interrupted)

    def ignore(self) -> None:
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_IGN)  # finish the logs even on a second Ctrl-C

    def restore(self) -> None:
        for s, h in self.old.items():
            signal.signal(s, h)


class Ready:
    """Robots whose liveliness token is up, as the hub sees them."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.alive: set[str] = set()

    def on_change(self, robot: str, alive: bool) -> None:
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(robot)

    def snapshot(self) -> set[str]:
        with self.lock:
            return set(self.alive)
