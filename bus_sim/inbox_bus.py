"""The Bus with every robot in one process: a query lands in the target robot's inbox and is
handled on that robot's own thread (its `spin_once` loop), exactly as over Zenoh.

`InboxNetwork` is the shared medium (who serves which key, who is alive); each robot gets its
own `InboxBus` on it, with its own ledger. Robots and their code are the real ones: a whole
fleet (supervisor, student, teachers) runs in-process behind the same `Bus` interface, for
fast tests and benchmarks. Message bytes, sequence numbers and ledgers are those of a Zenoh
run; only the transport (and its send times) differ.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

from bus_sim.bus import Bus, IncomingQuery, IncomingReply, IncomingSample
from protocol import keys
from recordings.ledger import Ledger

AliveCallback = Callable[[str, bool], None]


class InboxNetwork:
    """Robots of one process: key -> the bus serving it; presence and who watches it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._robots: dict[str, InboxBus] = {}
        self._served: dict[str, InboxBus] = {}
        self._alive: set[str] = set()
        self._watchers: list[AliveCallback] = []
        self._subscribers: list[tuple[str, str, InboxBus]] = []  # (pattern, name, bus)

    def attach(self, bus: InboxBus) -> None:
        with self._lock:
            if bus.robot in self._robots:
                raise ValueError(f"robot id {bus.robot!r} is already on this network")
            self._robots[bus.robot] = bus

    def detach(self, bus: InboxBus) -> None:
        with self._lock:
            self._robots.pop(bus.robot, None)
            for key in [k for k, b in self._served.items() if b is bus]:
                del self._served[key]
            self._subscribers = [s for s in self._subscribers if s[2] is not bus]
        self.set_alive(bus.robot, False)

    def subscribe(self, pattern: str, name: str, bus: InboxBus) -> None:
        with self._lock:
            self._subscribers.append((pattern, name, bus))

    def publish(self, key: str, payload: bytes) -> None:
        """Every matching subscription gets the sample in its robot's inbox, in order."""
        with self._lock:
            targets = [(n, b) for p, n, b in self._subscribers if keys.matches(p, key)]
        for name, bus in targets:
            bus.enqueue(IncomingSample(key, name, payload))

    def serve(self, key: str, bus: InboxBus) -> None:
        with self._lock:
            self._served[key] = bus

    def server(self, key: str) -> InboxBus | None:
        with self._lock:
            return self._served.get(key)

    def set_alive(self, robot: str, alive: bool) -> None:
        with self._lock:
            if (robot in self._alive) == alive:
                return
            (self._alive.add if alive else self._alive.discard)(robot)
            watchers = list(self._watchers)
        for w in watchers:  # outside the lock: a watcher may ask the network again
            w(robot, alive)

    def watch(self, on_change: AliveCallback) -> None:
        """on_change(robot, alive) for every robot alive now (history), then every change."""
        with self._lock:
            self._watchers.append(on_change)
            now = sorted(self._alive)
        for r in now:
            on_change(r, True)


class InboxBus(Bus):
    """One robot's bus on an InboxNetwork (a fresh network of its own if none is given)."""

    def __init__(self, run: str, robot: str, ledger: Ledger, *,
                 network: InboxNetwork | None = None, **kw: object) -> None:
        super().__init__(run, robot, ledger, **kw)  # type: ignore[arg-type]
        self.network = network if network is not None else InboxNetwork()
        self.network.attach(self)
        self._closed = False

    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        target = self.network.server(key)
        if target is None:
            return []  # nobody serves the key: no reply, as from a peer that is gone
        box: queue.Queue[bytes | None] = queue.Queue(maxsize=1)
        _, _, endpoint = keys.parse(key)
        target.enqueue(IncomingQuery(key, endpoint, payload, respond=box.put_nowait,
                                     discard=lambda: box.put_nowait(None)))
        try:
            reply = box.get(timeout=timeout)
        except queue.Empty:
            return []  # too slow: the caller sees no reply (a late answer is dropped)
        return [] if reply is None else [reply]

    def _start_ask(self, key: str, payload: bytes, timeout: float, seq: int) -> None:
        target = self.network.server(key)
        if target is None:  # nobody serves the key: no reply, as from a peer that is gone
            self.enqueue(IncomingReply(seq, None))
            return
        _, _, endpoint = keys.parse(key)
        target.enqueue(IncomingQuery(
            key, endpoint, payload, respond=lambda b: self.enqueue(IncomingReply(seq, b)),
            discard=lambda: self.enqueue(IncomingReply(seq, None))))

    def enqueue(self, item: IncomingQuery | IncomingSample | IncomingReply) -> None:
        """A query or publication for this robot: its own thread handles it (`spin_once`)."""
        self._inbox.put(item)

    def _put(self, key: str, payload: bytes) -> None:
        self.network.publish(key, payload)

    def _declare_subscriber(self, pattern: str, name: str) -> None:
        self.network.subscribe(pattern, name, self)

    def _declare_queryable(self, key: str, endpoint: str) -> None:
        self.network.serve(key, self)

    def declare_alive(self) -> None:
        self.network.set_alive(self.robot, True)

    def watch_alive(self, on_change: AliveCallback) -> None:
        self.network.watch(on_change)

    def deliver(self, endpoint: str, payload: bytes) -> bytes:
        """Handle one raw query on the caller's thread and return the reply bytes (fuzzing:
        a message exactly as one received, through the robot's real dispatch)."""
        out: list[bytes] = []
        self._handle(IncomingQuery(keys.key(self.run, self.robot, endpoint), endpoint, payload,
                                   respond=out.append, discard=lambda: None))
        if len(out) != 1:
            raise RuntimeError(f"a query got {len(out)} replies, expected exactly one")
        return out[0]

    def close(self) -> None:
        """Leave the network: presence ends, queries left in the inbox are released."""
        if not self._closed:
            self._closed = True
            self._drain_inbox()
            self.network.detach(self)
            self.ledger.close()
