"""A Bus that plays one robot's recorded world: recorded requests in, recorded replies back.

The robot's own code runs unchanged; what it sends is logged by its ledger exactly as on Zenoh,
so the replay's log can be compared with the recording message by message
(recordings.replay.compare). Used by `fleet replay` (docs/recordings.md).
"""

from __future__ import annotations

from collections.abc import Callable

from bus_sim.bus import Bus, IncomingQuery, IncomingReply, IncomingSample, envelope_origin
from protocol import keys
from recordings.ledger import Ledger
from recordings.replay_script import Script


class ReplayEnded(Exception):
    """Every recorded input has been handled (the recording of this robot ends here)."""


class ReplayBus(Bus):
    """Feeds `script.inputs` to the robot one at a time; answers its requests from the script."""

    def __init__(self, run: str, robot: str, ledger: Ledger, script: Script, **kw: object) -> None:
        super().__init__(run, robot, ledger, **kw)  # type: ignore[arg-type]
        self.script = script
        self._next = 0
        # (replier, reply seq) -> our request it answered: answers to asynchronous requests
        # (`ask`) are among the recorded inputs, fed where the robot handled them.
        self._answer_of: dict[tuple[str, int], int] = {}
        for req, replies in script.answers.items():
            for r in replies:
                if r is not None and (o := envelope_origin(r.data)) is not None:
                    self._answer_of.setdefault(o, req)

    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        origin = envelope_origin(payload)
        replies = self.script.answers.get(origin[1]) if origin is not None else None
        if not replies:
            return []  # a request the recording never saw (or sent fewer times): no answer
        reply = replies.pop(0)  # the answer to this sending of it
        return [reply.data] if reply is not None else []

    def _start_ask(self, key: str, payload: bytes, timeout: float, seq: int) -> None:
        pass  # its answer is one of the recorded inputs, fed when the robot handled it

    def _declare_queryable(self, key: str, endpoint: str) -> None:
        pass  # queries come from the script

    def spin_once(self, timeout: float | None = 0.1) -> bool:
        if self._next >= len(self.script.inputs):
            raise ReplayEnded(f"{self.robot}: all {len(self.script.inputs)} recorded inputs "
                              "handled")
        r = self.script.inputs[self._next]
        self._next += 1
        _, robot, endpoint = keys.parse(r.topic)
        origin = envelope_origin(r.data)
        if robot != self.robot and origin in self._answer_of:  # the answer to one of its asks
            self._answered(IncomingReply(self._answer_of[origin], r.data))
            return True
        if robot != self.robot:  # a publication it received
            name = self.subscription_for(r.topic)
            if name is None:
                raise RuntimeError(f"{self.robot} does not subscribe to {r.topic}, where the "
                                   "recording has an input")
            self._deliver(IncomingSample(r.topic, name, r.data))
            return True
        if endpoint not in self._services:
            raise RuntimeError(f"{self.robot} does not serve {endpoint!r}, where the recording "
                               f"has input {r.topic}")
        self._handle(IncomingQuery(r.topic, endpoint, r.data, respond=lambda _b: None,
                                   discard=lambda: None))
        return True

    def _put(self, key: str, payload: bytes) -> None:
        pass  # a publication is logged by the ledger; nobody else is here to receive it

    def _declare_publisher(self, key: str, cache: int) -> None:
        pass  # nobody joins late in a replay: there is no cache to keep

    def _declare_subscriber(self, pattern: str, name: str, *, history: bool = False,
                            recovery: bool = False, direct: bool = False) -> None:
        pass  # publications come from the script, recovered ones where they were handled

    def _undeclare_subscriber(self, pattern: str, name: str) -> None:
        pass

    def declare_alive(self) -> None:
        pass

    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        pass

    def close(self) -> None:
        self.ledger.close()
