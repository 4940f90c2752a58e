"""The Bus over a real Zenoh session (client of the fleet's hub, loopback only)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from functools import partial

import zenoh
import zenoh.ext as zext

from bus_sim.bus import Bus, IncomingQuery, IncomingReply, IncomingSample
from bus_sim.identity import Credentials
from bus_sim.zenoh_config import robot_config
from protocol import keys
from recordings.ledger import Ledger

ENCODING = zenoh.Encoding("application/msgpack")
NO_CONSOLIDATION = zenoh.ConsolidationMode.NONE
# Advanced publications: a publisher sends its last sequence number this often when it has
# changed (a "sporadic heartbeat"), so a subscriber also notices, and recovers from the
# publisher's cache, a lost *last* sample, not only gaps that a later sample reveals.
HEARTBEAT_S = 0.5
PEER_ALIVE_TIMEOUT_S = 3.0  # a liveliness query ends as soon as every router has answered


class ZenohBus(Bus):
    """One Zenoh session per robot; queries go through the hub with reliable transport."""

    def __init__(self, run: str, robot: str, ledger: Ledger, *, hub: str | None = None,
                 config: zenoh.Config | None = None, credentials: Credentials | None = None,
                 **kw: object) -> None:
        super().__init__(run, robot, ledger, **kw)  # type: ignore[arg-type]
        if config is None:
            if hub is None:
                raise ValueError("ZenohBus needs a hub endpoint or an explicit config")
            config = robot_config(hub, credentials)
        self.session = zenoh.open(config)
        self._entities: list[object] = []
        self._starting: zenoh.LivelinessToken | None = None
        self._publishers: dict[str, zext.AdvancedPublisher] = {}
        self._plain: dict[tuple[str, str], zenoh.Subscriber] = {}  # (pattern, name) -> it
        self._closed = False

    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        return self._start_get(key, payload, timeout)()

    def _start_get(self, key: str, payload: bytes,
                   timeout: float) -> Callable[[], list[bytes]]:
        # session.get sends at once and returns a channel of replies: the caller logs the
        # request while it travels, then collects. A robot answers once, so: no consolidation
        # (zenoh's default may hold replies back until the query ends) and the first answer
        # is returned as it arrives, without waiting for the queryable's final message, which
        # the robot's thread sends after the reply.
        replies = self.session.get(key, payload=payload, encoding=ENCODING, timeout=timeout,
                                   congestion_control=zenoh.CongestionControl.BLOCK,
                                   consolidation=NO_CONSOLIDATION)

        def collect() -> list[bytes]:
            # An error reply from zenoh itself (e.g. "Timeout") means no answer from the robot.
            for reply in replies:
                if reply.ok is not None:
                    return [reply.ok.payload.to_bytes()]
            return []

        return collect

    def _start_ask(self, key: str, payload: bytes, timeout: float, seq: int) -> None:
        # The first answer, or None once the query ends without one (the peer is gone, or
        # zenoh's own "Timeout"), lands in the inbox exactly once, from a zenoh thread.
        put, lock, done = self._inbox.put, threading.Lock(), []

        def once(data: bytes | None) -> None:
            with lock:
                if done:
                    return
                done.append(True)
            put(IncomingReply(seq, data))

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                once(reply.ok.payload.to_bytes())

        self.session.get(key, zenoh.handlers.Callback(on_reply, lambda: once(None)),
                         payload=payload, encoding=ENCODING, timeout=timeout,
                         congestion_control=zenoh.CongestionControl.BLOCK,
                         consolidation=NO_CONSOLIDATION)

    def _declare_queryable(self, key: str, endpoint: str) -> None:
        put = self._inbox.put
        if endpoint == keys.STATUS:
            # Presence is answered on zenoh's thread, so a robot busy with a stage still says
            # who it is; it is a fixed body, kept apart from the books (Bus._answer_apart).
            put = self._handle

        # Status is answered on zenoh's thread already (above), apart from the books.
        inline = endpoint != keys.STATUS and self._services[endpoint].inline
        try_inline = self._try_inline

        def on_query(query: zenoh.Query) -> None:
            # Runs on a zenoh thread: only enqueue (little work, so the zenoh thread is free
            # again at once); the robot's own thread decodes, answers and replies. An inline
            # endpoint's query is answered right here if the robot's thread is idle.
            payload = query.payload.to_bytes() if query.payload is not None else b""
            item = IncomingQuery(key, endpoint, payload, partial(_respond, query, key),
                                 query.drop)
            if not (inline and try_inline(item)):
                put(item)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def peer_alive(self, robot: str, endpoint: str = keys.ALIVE) -> bool:
        # The tokens the routers know of now (a mesh's too); one reply per live token.
        replies = self.session.liveliness().get(keys.key(self.run, robot, endpoint),
                                                timeout=PEER_ALIVE_TIMEOUT_S)
        return any(r.ok is not None for r in replies)

    def _put(self, key: str, payload: bytes) -> None:
        # Blocking: the default DROP congestion control loses bursts silently, and every
        # published byte is in the ledger (DESIGN.md, Zenoh facts); puts are reliable by
        # default over the hub's TCP links.
        pub = self._publishers.get(key)
        if pub is not None:
            pub.put(payload)  # encoding and congestion control were set at declaration
        else:
            self.session.put(key, payload, encoding=ENCODING,
                             congestion_control=zenoh.CongestionControl.BLOCK)

    def _declare_publisher(self, key: str, cache: int) -> None:
        # Cache: late or lossy subscribers fetch missed samples from here. Miss detection:
        # samples are numbered, so a subscriber sees a gap. Publisher detection: a liveliness
        # token, so a subscriber's history also reaches publishers that appear after it.
        pub = zext.declare_advanced_publisher(
            self.session, key, encoding=ENCODING,
            congestion_control=zenoh.CongestionControl.BLOCK,
            cache=zext.CacheConfig(max_samples=cache),
            sample_miss_detection=zext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S),
            publisher_detection=True)
        self._publishers[key] = pub
        self._entities.append(pub)

    def _declare_subscriber(self, pattern: str, name: str, *, history: bool = False,
                            recovery: bool = False, direct: bool = False) -> None:
        put = self._inbox.put

        def on_sample(sample: zenoh.Sample) -> None:
            # A zenoh thread: only enqueue; the robot's own thread decodes and handles it.
            put(IncomingSample(str(sample.key_expr), name, sample.payload.to_bytes()))

        if not (history or recovery):
            # A plain Python callback gets a thread of its own (zenoh-python's "indirect"
            # callbacks): ~1.4 ms to declare here, against ~0.04 ms run on zenoh's receiving
            # thread, which only enqueues (docs/benchmarks.md, the living fleet at 256).
            handler = zenoh.handlers.Callback(on_sample, indirect=False) if direct else on_sample
            sub = self.session.declare_subscriber(pattern, handler)
            self._entities.append(sub)
            self._plain[(pattern, name)] = sub
            return
        sub = zext.declare_advanced_subscriber(
            self.session, pattern, on_sample,
            history=zext.HistoryConfig(detect_late_publishers=True) if history else None,
            recovery=zext.RecoveryConfig(heartbeat=True) if recovery else None,
            subscriber_detection=True)
        self._entities.append(sub)
        self._entities.append(sub.sample_miss_listener(
            lambda miss: self._on_miss(name, int(miss.nb))))

    def _undeclare_subscriber(self, pattern: str, name: str) -> None:
        sub = self._plain.pop((pattern, name), None)
        if sub is not None:
            self._entities.remove(sub)
            sub.undeclare()

    def declare_alive(self) -> None:
        token = self.session.liveliness().declare_token(
            keys.key(self.run, self.robot, keys.ALIVE))
        self._entities.append(token)
        if self._starting is not None:  # serving now: no longer preparing
            self._entities.remove(self._starting)
            self._starting.undeclare()
            self._starting = None

    def declare_starting(self) -> None:
        self._starting = self.session.liveliness().declare_token(
            keys.key(self.run, self.robot, keys.STARTING))
        self._entities.append(self._starting)

    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                _, robot, _ = keys.parse(str(sample.key_expr))
            except ValueError:
                return
            on_change(robot, sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(
            keys.alive_pattern(self.run), on_sample, history=True)
        self._entities.append(sub)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._drain_inbox()
            for e in reversed(self._entities):
                try:
                    e.undeclare()  # type: ignore[attr-defined]
                except Exception:  # noqa: BLE001 - already gone with the session
                    pass
            self.session.close()
        finally:
            self.ledger.close()


def _respond(query: zenoh.Query, key: str, data: bytes) -> None:
    """Reply with the concrete key, then release the query: a Query kept alive makes the
    caller wait for its timeout."""
    try:
        query.reply(key, data, encoding=ENCODING)
    finally:
        query.drop()
