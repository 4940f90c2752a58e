"""The Bus with every robot in one process: a query lands in the target robot's inbox and is
handled on that robot's own thread (its `spin_once` loop), exactly as over Zenoh.

`InboxNetwork` is the shared medium (who serves which key, who is alive); each robot gets its
own `InboxBus` on it, with its own ledger. Robots and their code are the real ones: a whole
fleet (supervisor, student, teachers) runs in-process behind the same `Bus` interface, for
fast tests and benchmarks. Message bytes, sequence numbers and ledgers are those of a Zenoh
run; only the transport (and its send times) differ.

Advanced publications behave as Zenoh's: a publisher's cache keeps its last samples, a
subscriber with history gets them when it subscribes (and from publishers that appear later,
with their first sample), one with recovery gets a missed sample from the cache when a later
sample, or `heartbeat()`, reveals the gap. `lose` drops chosen deliveries (tests).
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from bus_sim.bus import Bus, IncomingQuery, IncomingReply, IncomingSample
from protocol import keys
from recordings.ledger import Ledger

AliveCallback = Callable[[str, bool], None]
# (key, subscriber robot, the sample's number on its key): True drops this delivery.
LossRule = Callable[[str, str, int], bool]


@dataclass
class _Sub:
    pattern: str
    name: str
    bus: InboxBus
    history: bool = False
    recovery: bool = False
    last: dict[str, int] = field(default_factory=dict)  # key -> newest sample number handed
    chunks: tuple[str, ...] = ()  # the pattern's chunks, split once

    def __post_init__(self) -> None:
        self.chunks = tuple(self.pattern.split("/"))

    def matches(self, chunks: list[str]) -> bool:
        """keys.matches(self.pattern, key) for a key already split (publish splits it once)."""
        return len(chunks) == len(self.chunks) and all(
            x == "*" or x == y for x, y in zip(self.chunks, chunks, strict=True))


class InboxNetwork:
    """Robots of one process: key -> the bus serving it; presence and who watches it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._robots: dict[str, InboxBus] = {}
        self._served: dict[str, InboxBus] = {}
        self._alive: set[str] = set()
        self._watchers: list[AliveCallback] = []
        self._subscribers: list[_Sub] = []
        self._caches: dict[str, deque[tuple[int, bytes]]] = {}  # advanced key -> samples
        self._numbers: dict[str, int] = {}  # advanced key -> samples published so far
        self.lose: LossRule | None = None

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
            self._subscribers = [s for s in self._subscribers if s.bus is not bus]
            for key in [k for k in self._caches if keys.parse(k)[1] == bus.robot]:
                del self._caches[key]  # its publishers' caches go with the robot
                del self._numbers[key]
        self.set_alive(bus.robot, False)

    def subscribe(self, pattern: str, name: str, bus: InboxBus, *, history: bool = False,
                  recovery: bool = False) -> None:
        sub = _Sub(pattern, name, bus, history, recovery)
        with self._lock:
            self._subscribers.append(sub)
            if history:  # what the advanced publishers still cache, key by key
                for key in sorted(k for k in self._caches if keys.matches(pattern, k)):
                    for number, payload in self._caches[key]:
                        bus.enqueue(IncomingSample(key, name, payload))
                        sub.last[key] = number

    def unsubscribe(self, pattern: str, name: str, bus: InboxBus) -> None:
        with self._lock:
            self._subscribers = [s for s in self._subscribers
                                 if not (s.bus is bus and s.name == name and s.pattern == pattern)]

    def declare_publisher(self, key: str, cache: int) -> None:
        with self._lock:
            self._caches[key] = deque(maxlen=cache)
            self._numbers[key] = 0

    def publish(self, key: str, payload: bytes) -> None:
        """Every matching subscription gets the sample in its robot's inbox, in order (once
        per subscription, however many of its key expressions match, as Zenoh sends a
        sample once to a session)."""
        with self._lock:
            number = None
            if key in self._caches:
                number = self._numbers[key]
                self._numbers[key] = number + 1
                self._caches[key].append((number, payload))
            targets, seen, chunks = [], set(), key.split("/")
            for s in self._subscribers:
                if (id(s.bus), s.name) not in seen and s.matches(chunks):
                    seen.add((id(s.bus), s.name))
                    targets.append(s)
            for sub in targets:
                if number is None:
                    sub.bus.enqueue(IncomingSample(key, sub.name, payload))
                    continue
                if number > sub.last.get(key, -1) + 1 and (sub.recovery or sub.history):
                    self._recover(sub, key, number)  # the gap this sample reveals
                if self.lose is not None and self.lose(key, sub.bus.robot, number):
                    continue
                sub.bus.enqueue(IncomingSample(key, sub.name, payload))
                sub.last[key] = number

    def heartbeat(self) -> None:
        """What a publisher's heartbeat does: subscribers with recovery learn the newest
        sample number of every advanced key and fetch what they missed."""
        with self._lock:
            for sub in self._subscribers:
                if not sub.recovery:
                    continue
                for key, n in self._numbers.items():
                    if keys.matches(sub.pattern, key) and n - 1 > sub.last.get(key, -1):
                        self._recover(sub, key, n)

    def _recover(self, sub: _Sub, key: str, upto: int) -> None:
        """Hand `sub` the cached samples of `key` it has not had, below number `upto`."""
        start = sub.last.get(key, -1) + 1
        if not sub.recovery and start > 0:
            return  # history only: a sample lost later stays lost
        have = {n: p for n, p in self._caches[key]}
        for n in range(start, upto):
            if n in have:
                sub.bus.enqueue(IncomingSample(key, sub.name, have[n]))
                sub.last[key] = n
            else:
                sub.bus._on_miss(sub.name, 1)  # fell out of the cache: lost for good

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

    def _declare_publisher(self, key: str, cache: int) -> None:
        self.network.declare_publisher(key, cache)

    def _declare_subscriber(self, pattern: str, name: str, *, history: bool = False,
                            recovery: bool = False, direct: bool = False) -> None:
        self.network.subscribe(pattern, name, self, history=history, recovery=recovery)

    def _undeclare_subscriber(self, pattern: str, name: str) -> None:
        self.network.unsubscribe(pattern, name, self)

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
