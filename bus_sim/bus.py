"""The Bus every robot talks to: typed request/serve over key expressions, counted in a ledger."""

from __future__ import annotations

import itertools
import queue
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import msgspec

from bus_sim.link import LinkSession, Lost, WindowClosed
from protocol import keys
from protocol.envelope import (
    DEFAULT_MAX_BYTES,
    Envelope,
    ProtocolError,
    decode,
    decode_as,
    encode,
    encode_with_kind,
)
from protocol.messages import REGISTRY, Body, Error
from recordings.ledger import Ledger

Handler = Callable[[Envelope, Body], Body]


class BusUnavailable(ProtocolError):
    """No reply arrived (peer gone, or timeout)."""

    def __init__(self, detail: str) -> None:
        super().__init__("unavailable", detail)


class RemoteError(ProtocolError):
    """The peer answered with a typed error."""


@dataclass(slots=True)
class IncomingQuery:
    """A query waiting in the robot's inbox; `respond` sends the reply bytes exactly once."""

    key: str
    endpoint: str
    payload: bytes
    respond: Callable[[bytes], None]
    discard: Callable[[], None]


@dataclass(slots=True)
class IncomingSample:
    """A publication waiting in the robot's inbox (`subscription` names who asked for it)."""

    key: str
    subscription: str
    payload: bytes


SampleHandler = Callable[[Envelope, Body], None]
# A followed subscription's handler also gets the publication's key (Bus.follow).
KeyedHandler = Callable[[Envelope, Body, str], None]


@dataclass(slots=True)
class IncomingReply:
    """The answer to one of our asynchronous requests (`Bus.ask`); None: no answer came."""

    request: int  # the seq of our request it answers
    payload: bytes | None


@dataclass(frozen=True, slots=True)
class AskResult:
    """How an asynchronous request ended: the validated reply, or the error that ended it."""

    env: Envelope | None = None
    body: Body | None = None
    error: Exception | None = None
    bytes: int = 0  # every attempt's request, and every answer that came back
    messages: int = 0


@dataclass
class _Ask:
    key: str
    robot: str
    body: Body
    accept: frozenset[str] | None
    link: LinkSession | None
    timeout: float
    on_done: Callable[[AskResult], None]
    attempt: int = 0
    bytes: int = 0
    messages: int = 0

    def done(self, env: Envelope | None = None, body: Body | None = None,
             error: Exception | None = None) -> None:
        self.on_done(AskResult(env, body, error, self.bytes, self.messages))


@dataclass
class _Service:
    handler: Handler
    accept: frozenset[str]
    inline: bool = False  # may run on the transport's thread while the robot's thread waits
    body: type[Body] | None = None  # the one kind accepted, decoded in one pass (decode_as)


@dataclass
class _Subscription:
    pattern: str  # key expression: fleet/<run>/<robot or *>/<endpoint>
    handler: SampleHandler | KeyedHandler
    accept: frozenset[str]
    received: int = 0  # bytes of the publications handed to the handler
    # Bus.follow: the key expressions declared now (the subscription moves), else None.
    patterns: set[str] | None = None


class Bus(ABC):
    """Transport-independent half of the bus: envelopes, sequence numbers, ledger, dispatch.

    Robots are single-threaded: queries land in an inbox (transport threads only enqueue) and
    `spin_once` handles them on the caller's thread, one at a time. An endpoint served with
    `inline=True` is the exception that keeps the rule: while the robot's thread waits in
    `spin_once` (and only then), its query is handled on the transport's thread that brought
    it, with the robot's thread held back until it is done — still one handler at a time,
    never beside the robot's own code, but without waking a second thread per query.
    """

    def __init__(self, run: str, robot: str, ledger: Ledger, *,
                 max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        self.run = keys.check_id(run, "run id")
        self.robot = keys.check_id(robot, "robot id")
        self.ledger = ledger
        self.max_bytes = max_bytes
        self.stage = 0  # stage stamped on requests this robot sends
        self._seq = 0
        self._services: dict[str, _Service] = {}
        self._keys: dict[tuple[str, str], str] = {}  # (robot, endpoint) -> checked key
        # key -> the body class its robot answered with last: the guess of decode_as.
        self._reply_body: dict[str, type[Body]] = {}
        # SimpleQueue (C, one lock) hands a query from the transport's thread to the robot's
        # thread in about half the time of queue.Queue (a Python Condition); see
        # docs/benchmarks.md, "Where the round trip goes".
        self._inbox: queue.SimpleQueue[IncomingQuery | IncomingSample | IncomingReply] = (
            queue.SimpleQueue())
        self._subscriptions: dict[str, _Subscription] = {}
        self._caches: dict[str, int] = {}  # key -> cache size of its advanced publisher
        self.missed: dict[str, int] = {}  # subscription -> samples lost beyond recovery
        # Bus.follow: the last payload handled per publishing robot, so a publication that
        # matches two of a subscription's key expressions is handled once.
        self._followed: dict[str, bytes] = {}
        # Wall seconds of this robot's thread in spin_once: waiting for the inbox, and
        # handling queries, publications and answers (docs/benchmarks.md, the living fleet).
        self.work = {"idle_s": 0.0, "query_s": 0.0, "sample_s": 0.0, "reply_s": 0.0}
        self._asks: dict[int, _Ask] = {}  # our request seq -> its asynchronous exchange
        # The run's members (its plan's robots and supervisor identities). Requests from anyone
        # else, and every status query, are answered apart from the run's books: not logged,
        # not in sent/received, replies numbered on a counter of their own (docs/protocol.md,
        # "Clients outside the run"). None: everyone is a member.
        self.members: frozenset[str] | None = None
        self._outside_seq = itertools.count()  # thread-safe in CPython (status replies)
        # Inline handling (serve(inline=True)): `_busy` is held by the robot's thread except
        # while it waits in spin_once; a transport thread that takes it may handle the query
        # itself. A failure there is kept and raised on the robot's thread (as if it had
        # handled the query), and a request made from an inline handler is refused.
        self._busy = threading.Lock()
        self._busy.acquire()
        self._inline_on = False
        self._inline_failure: BaseException | None = None
        self._inline_here = threading.local()

    # --- transport primitives ----------------------------------------------------------------
    @abstractmethod
    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        """Send one query and return the reply payloads ([] when nobody answered)."""

    def _start_get(self, key: str, payload: bytes,
                   timeout: float) -> Callable[[], list[bytes]]:
        """Send one query; the returned function waits for and returns its reply payloads.

        Transports that send asynchronously override this so the caller can do its
        bookkeeping while the query is in flight; the default is `_get`, synchronously.
        """
        replies = self._get(key, payload, timeout)
        return lambda: replies

    def _start_ask(self, key: str, payload: bytes, timeout: float, seq: int) -> None:
        """Send one query without waiting; its answer (or None) reaches `self._inbox` as an
        IncomingReply for `seq`. This default waits for it (transports override it)."""
        replies = self._get(key, payload, timeout)
        self._inbox.put(IncomingReply(seq, replies[0] if replies else None))

    @abstractmethod
    def _declare_queryable(self, key: str, endpoint: str) -> None:
        """Start delivering queries on `key` to `self._inbox`."""

    def peer_alive(self, robot: str, endpoint: str = keys.ALIVE) -> bool:
        """Whether a robot of this run with id `robot` has its liveliness token up now (or,
        with `endpoint` = STARTING, its token of a robot still preparing)."""
        return False

    def _put(self, key: str, payload: bytes) -> None:
        """Publish one message on `key`, reliably (a transport that publishes overrides it);
        through the advanced publisher of `key` if one was declared."""
        raise NotImplementedError(f"{type(self).__name__} does not publish")

    def _declare_publisher(self, key: str, cache: int) -> None:
        """An advanced publisher on `key`: it keeps its last `cache` samples for subscribers
        that join late or miss one, announces itself and numbers its samples."""
        raise NotImplementedError(f"{type(self).__name__} has no advanced publications")

    def _declare_subscriber(self, pattern: str, name: str, *, history: bool = False,
                            recovery: bool = False, direct: bool = False) -> None:
        """Start delivering publications matching `pattern` to `self._inbox` as `name`; with
        `history`, first those the advanced publishers still cache (also of publishers that
        appear later); with `recovery`, also samples it missed, from their caches. `direct`:
        enqueue on the transport's own receiving thread (cheap to declare and undeclare, as
        Bus.follow does every tick, and in the order the samples arrived)."""
        raise NotImplementedError(f"{type(self).__name__} does not subscribe")

    def _undeclare_subscriber(self, pattern: str, name: str) -> None:
        """Stop delivering publications matching `pattern` as `name` (Bus.follow moved)."""
        raise NotImplementedError(f"{type(self).__name__} does not unsubscribe")

    def _on_miss(self, name: str, count: int) -> None:
        """The transport saw `count` samples of subscription `name` that it could not recover
        (transport threads call it; an int add under the GIL)."""
        self.missed[name] = self.missed.get(name, 0) + count

    @abstractmethod
    def declare_alive(self) -> None:
        """Announce presence (liveliness token on `fleet/<run>/<robot>/alive`)."""

    def declare_starting(self) -> None:  # noqa: B027 - optional: an in-process bus needs none
        """Announce a robot that prepares (trains) before it serves: a liveliness token on
        `fleet/<run>/<robot>/starting`, withdrawn when it declares itself alive."""

    @abstractmethod
    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """Call on_change(robot, alive) for every presence change in this run."""

    @abstractmethod
    def close(self) -> None:
        """Undeclare everything and close the session and the ledger."""

    def _drain_inbox(self) -> None:
        """Release queries nobody will answer, so their callers do not wait for a timeout."""
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, IncomingQuery):
                item.discard()

    # --- messages ------------------------------------------------------------------------------
    def _envelope(self, body: Body, dst: str, stage: int) -> tuple[bytes, int, int]:
        seq, self._seq = self._seq, self._seq + 1
        t = time.time_ns()
        payload = encode(body, run=self.run, src=self.robot, dst=dst, seq=seq, stage=stage, t=t)
        return payload, seq, t

    def _send(self, key: str, body: Body, dst: str, stage: int) -> bytes:
        payload, _, record = self._outgoing(key, body, dst, stage)
        record()
        return payload

    def _outgoing(self, key: str, body: Body, dst: str,
                  stage: int) -> tuple[bytes, int, Callable[[], None]]:
        """Encode one message: (payload, seq, record); `record` counts and logs it (once).

        The log time is taken now, before the message leaves, as when logging came first;
        callers hand the bytes to the transport before calling `record`.
        """
        seq, self._seq = self._seq, self._seq + 1
        t = time.time_ns()
        payload, kind = encode_with_kind(body, self.run, self.robot, dst, seq, stage, t)
        log_time = time.time_ns()

        def record() -> None:
            self.ledger.on_send(key, payload, kind=kind, dst=dst, seq=seq, stage=stage, t=t,
                                log_time=log_time)

        return payload, seq, record

    def request(self, robot: str, endpoint: str, body: Body, *, timeout: float,
                accept: Iterable[str] | None = None, link: LinkSession | None = None,
                duplicate: bool = False) -> tuple[Envelope, Body]:
        """Query one robot's endpoint; return its validated reply or raise a ProtocolError.

        With a `link`, each attempt's request and reply cross the simulated link: a lost one
        is retried per the link's policy (each attempt is a real, counted message), and
        WindowClosed / Lost end the exchange. `duplicate` sends every request twice (a
        fault): the receiver must answer both identically; the second answer is dropped.
        """
        key = self._keys.get((robot, endpoint))
        if key is None:  # checked once per peer endpoint, not on every request
            key = self._keys[(robot, endpoint)] = keys.key(self.run, robot, endpoint)
        if link is None:
            payload, seq, record = self._outgoing(key, body, robot, self.stage)
            origin = (self.robot, seq)
            return self._decode_reply(self._exchange(key, payload, timeout, record, origin),
                                      robot, key, accept, origin)
        for attempt in range(link.spec.retries + 1):
            if attempt:
                link.backoff(attempt)
            payload, seq, record = self._outgoing(key, body, robot, self.stage)
            if not link.transfer(len(payload)):
                record()
                self.ledger.on_lost(payload)  # lost on the way: the peer never hears it
                continue
            if duplicate:  # the same bytes again: logged and counted as a second message
                record()
                env0, _ = decode(payload, max_bytes=len(payload))
                self.ledger.on_send(key, payload, kind=env0.kind, dst=env0.dst, seq=env0.seq,
                                    stage=env0.stage, t=env0.t)
                link.transfer(len(payload))
                first = self._get_one(key, payload, timeout)
                self.ledger.on_lost(first)  # the duplicate's answer is discarded unread
                link.transfer(len(first))
                raw = self._get_one(key, payload, timeout)
            else:
                raw = self._exchange(key, payload, timeout, record, (self.robot, seq))
                self.ledger.on_exchange((self.robot, seq), envelope_origin(raw))
            if not link.transfer(len(raw)):
                self.ledger.on_lost(raw)  # the answer was sent, but lost on the way back
                continue
            return self._decode_reply(raw, robot, key, accept)
        raise Lost(f"{key}: all {link.spec.retries + 1} attempts lost")

    def ask(self, robot: str, endpoint: str, body: Body, *, timeout: float,
            on_done: Callable[[AskResult], None], accept: Iterable[str] | None = None,
            link: LinkSession | None = None) -> None:
        """Query one robot's endpoint without waiting for the answer (a robot that asks can go
        on serving the queries of others: two robots may ask each other at once).

        `on_done(AskResult)` runs on this robot's thread: from `spin_once`, when the answer
        arrives, or at once when the link lost every attempt before one went out. Over a
        `link`, lost requests and answers are retried as in `request`. The answer is recorded
        among the inputs the robot handled, in order, so a replay feeds it at the same point.
        """
        key = self._keys.get((robot, endpoint))
        if key is None:
            key = self._keys[(robot, endpoint)] = keys.key(self.run, robot, endpoint)
        self._ask_attempt(_Ask(key, robot, body, frozenset(accept) if accept else None, link,
                               timeout, on_done))

    def _ask_attempt(self, a: _Ask) -> None:
        tries = a.link.spec.retries + 1 if a.link is not None else 1
        while a.attempt < tries:
            if a.attempt and a.link is not None:
                a.link.backoff(a.attempt)
            a.attempt += 1
            payload, seq, record = self._outgoing(a.key, a.body, a.robot, self.stage)
            a.bytes, a.messages = a.bytes + len(payload), a.messages + 1
            if a.link is not None:
                try:
                    arrived = a.link.transfer(len(payload))
                except WindowClosed as e:
                    record()
                    self.ledger.on_lost(payload)
                    a.done(error=e)
                    return
                if not arrived:
                    record()
                    self.ledger.on_lost(payload)  # lost on the way: the peer never hears it
                    continue
            self._asks[seq] = a
            try:
                self._start_ask(a.key, payload, a.timeout, seq)
            finally:
                record()
            return
        a.done(error=Lost(f"{a.key}: all {tries} attempts lost"))

    def _answered(self, r: IncomingReply) -> None:
        """The answer to our request `r.request` (or its absence): retry or hand it over."""
        a = self._asks.pop(r.request, None)
        if a is None:
            return
        origin = envelope_origin(r.payload) if r.payload is not None else None
        self.ledger.on_exchange((self.robot, r.request), origin)
        if r.payload is None:
            a.done(error=BusUnavailable(f"no reply from {a.key} within {a.timeout:g} s"))
            return
        a.bytes, a.messages = a.bytes + len(r.payload), a.messages + 1
        if origin is not None:
            self.ledger.on_input(*origin)  # handled here: a replay feeds it at this point
        if a.link is not None:
            try:
                arrived = a.link.transfer(len(r.payload))
            except WindowClosed as e:
                self.ledger.on_lost(r.payload)
                a.done(error=e)
                return
            if not arrived:
                self.ledger.on_lost(r.payload)  # sent, but lost on the way back: ask again
                self._ask_attempt(a)
                return
        try:
            env, body = self._decode_reply(r.payload, a.robot, a.key, a.accept)
        except ProtocolError as e:
            a.done(error=e)
            return
        a.done(env, body)

    def pending_asks(self) -> int:
        """Asynchronous requests still waiting for their answer."""
        return len(self._asks)

    def request_raw(self, key: str, payload: bytes, *, timeout: float) -> tuple[Envelope, Body]:
        """Re-send recorded request bytes verbatim (replay); counted like any request."""
        run, robot, _ = keys.parse(key)
        env, body = decode(payload, run=self.run, max_bytes=self.max_bytes)
        if run != self.run or env.src != self.robot or env.dst != robot:
            raise ValueError(f"recorded message {env.src}->{env.dst} does not fit key {key}")
        log_time = time.time_ns()

        def record() -> None:
            self.ledger.on_send(key, payload, kind=env.kind, dst=env.dst, seq=env.seq,
                                stage=env.stage, t=env.t, log_time=log_time)

        origin = (env.src, env.seq)
        return self._decode_reply(self._exchange(key, payload, timeout, record, origin), robot,
                                  key, None, origin)

    def _reply(self, key: str, payload: bytes, robot: str, timeout: float,
               accept: Iterable[str] | None) -> tuple[Envelope, Body]:
        return self._decode_reply(self._get_one(key, payload, timeout), robot, key, accept)

    def _get_one(self, key: str, payload: bytes, timeout: float) -> bytes:
        self._check_not_inline(key)
        replies = self._get(key, payload, timeout)
        # Which message answered which request: a replay feeds each robot exactly these.
        self.ledger.on_exchange(envelope_origin(payload),
                                envelope_origin(replies[0]) if replies else None)
        if not replies:
            raise BusUnavailable(f"no reply from {key} within {timeout:g} s")
        return replies[0]

    def _exchange(self, key: str, payload: bytes, timeout: float, record: Callable[[], None],
                  origin: tuple[str, int]) -> bytes:
        """Send one query (ours: `origin` = (sender, seq)) and return its reply; `record`
        counts and logs the request while it is in flight, off the round trip's path. The
        caller records which message answered it (`_decode_reply(..., origin)`)."""
        self._check_not_inline(key)
        try:
            collect = self._start_get(key, payload, timeout)
        finally:
            record()  # counted whether or not the transport took it, as before
        replies = collect()
        if not replies:
            self.ledger.on_exchange(origin, None)
            raise BusUnavailable(f"no reply from {key} within {timeout:g} s")
        return replies[0]

    def _decode_reply(self, raw: bytes, robot: str, key: str, accept: Iterable[str] | None,
                      origin: tuple[str, int] | None = None) -> tuple[Envelope, Body]:
        """Validate a reply; with the `origin` of our request, also record which message
        answered it (a replay feeds each robot exactly these), read off the decoded reply."""
        try:
            env, reply = decode_as(raw, self._reply_body.get(key), run=self.run,
                                   dst=self.robot, max_bytes=self.max_bytes)
        except ProtocolError:
            if origin is not None:
                self.ledger.on_exchange(origin, envelope_origin(raw))
            self.ledger.on_receive(raw, stage=None)
            raise
        if env.src != robot:  # a reply speaks for the robot asked (its key is that robot's)
            self.ledger.on_rejected(raw, "reply from another robot than asked")
            raise ProtocolError("rejected", f"a reply from {env.src!r} to a request to {robot!r}")
        if origin is not None:
            self.ledger.on_exchange(origin, (env.src, env.seq))
        self.ledger.on_receive(raw, stage=env.stage)
        if isinstance(reply, Error):
            raise RemoteError(reply.code, f"{robot}/{key.rsplit('/', 1)[-1]}: {reply.detail}")
        self._reply_body[key] = type(reply)
        if accept is not None and env.kind not in set(accept):
            raise ProtocolError("unexpected_kind", f"{robot} answered {env.kind!r}")
        return env, reply

    def serve(self, endpoint: str, handler: Handler, accept: Iterable[str], *,
              inline: bool = False) -> None:
        """Answer queries on this robot's `endpoint` with `handler` (only the kinds in accept).

        `inline`: while this robot's thread waits in `spin_once`, a query is handled on the
        transport's thread that received it (one thread hand-off less per round trip:
        docs/benchmarks.md). Only for handlers that never query other robots (such a request
        raises) and may run on any thread; the handlers still never overlap each other or
        the robot's own code (whatever thread spins this bus, one at a time).
        """
        kinds = frozenset(accept)
        self._services[endpoint] = _Service(
            handler, kinds, inline, REGISTRY.get(next(iter(kinds))) if len(kinds) == 1 else None)
        self._inline_on = self._inline_on or inline
        self._declare_queryable(keys.key(self.run, self.robot, endpoint), endpoint)

    def _try_inline(self, q: IncomingQuery) -> bool:
        """Handle `q` on this (transport) thread if the robot's thread is waiting in
        spin_once; False: it is busy (or closing), so the query goes to the inbox."""
        if not self._busy.acquire(blocking=False):
            return False
        try:
            self._inline_here.on = True
            self._handle(q)
        except BaseException as e:  # noqa: BLE001 - raised on the robot's thread instead
            self._inline_failure = self._inline_failure or e
            try:
                q.discard()  # the caller learns at once that no answer comes
            except Exception:  # noqa: BLE001 - already answered, or already released
                pass
        finally:
            self._inline_here.on = False
            self._busy.release()
        return True

    def _check_not_inline(self, key: str) -> None:
        if self._inline_on and getattr(self._inline_here, "on", False):
            raise RuntimeError(f"{key}: a handler served inline may not query other robots "
                               "(serve it without inline=True)")

    def publish(self, endpoint: str, body: Body, *, cache: int = 0,
                key: str | None = None) -> int:
        """Publish `body` on this robot's `endpoint` to every subscriber; return its seq.

        Sent reliably and logged by the sender like every message (receiver `everyone`);
        each subscriber counts what it receives. `cache` > 0 makes the endpoint an advanced
        publication (Zenoh's AdvancedPublisher): its last `cache` samples stay available to
        subscribers that join late (`subscribe(history=True)`) or miss one
        (`recovery=True`); the first publication on an endpoint fixes its cache. `key`: a
        concrete key of this robot's `endpoint` with a tail (a pose on spatial keys,
        keys.pose_key) instead of the endpoint's own key.
        """
        if key is not None:
            if keys.parse(key) != (self.run, self.robot, endpoint):
                raise ValueError(f"{key!r} is not a key of {self.robot}'s {endpoint}")
        else:
            key = self._keys.get((self.robot, endpoint))
        if key is None:
            key = self._keys[(self.robot, endpoint)] = keys.key(self.run, self.robot, endpoint)
        if cache:
            if isinstance(cache, bool) or not isinstance(cache, int) or cache < 0:
                raise ValueError(f"cache must be a sample count >= 0, got {cache!r}")
            if key not in self._caches:
                self._declare_publisher(key, cache)
                self._caches[key] = cache
            elif self._caches[key] != cache:
                raise ValueError(f"{key} already publishes with a cache of "
                                 f"{self._caches[key]} samples, not {cache}")
        payload, seq, record = self._outgoing(key, body, keys.EVERYONE, self.stage)
        try:
            self._put(key, payload)
        finally:
            record()
        return seq

    def subscribe(self, endpoint: str, handler: SampleHandler, accept: Iterable[str], *,
                  robot: str = "*", history: bool = False, recovery: bool = False) -> None:
        """Hand publications on `robot`'s `endpoint` (every robot's by default; never our own)
        to `handler`, on this robot's thread, in the order they arrive.

        `history`: also the samples advanced publishers still cache (a late joiner catches
        up, also with publishers that appear after it); `recovery`: a sample missed on the
        way is fetched again from its publisher's cache (Zenoh's AdvancedSubscriber). What
        could not be recovered is counted in `missed[<robot>/<endpoint>]`.
        """
        pattern = keys.pattern(self.run, robot, endpoint)
        name = f"{robot}/{endpoint}"
        self._subscriptions[name] = _Subscription(pattern, handler, frozenset(accept))
        if history or recovery:
            self._declare_subscriber(pattern, name, history=history, recovery=recovery)
        else:
            self._declare_subscriber(pattern, name)

    def follow(self, endpoint: str, handler: KeyedHandler, accept: Iterable[str],
               patterns: Iterable[str]) -> None:
        """Hand every robot's publications on `endpoint` whose keys match one of the key
        expressions `patterns` (keys.pose_pattern) to handler(env, body, key), once each
        however many of them it matches. Called again, the subscription moves to the new
        patterns: those it lacks are declared before those it no longer needs go, so a
        publication that matches the old and the new set is never missed on the way."""
        name = f"*/{endpoint}/follow"
        want = set(patterns)
        base = keys.pattern(self.run, "*", endpoint)
        for p in want:
            if not p.startswith(base + "/"):
                raise ValueError(f"{p!r} is no key expression under {base}")
        sub = self._subscriptions.get(name)
        if sub is None:
            sub = self._subscriptions[name] = _Subscription(base, handler, frozenset(accept),
                                                            patterns=set())
        assert sub.patterns is not None
        for p in sorted(want - sub.patterns):
            self._declare_subscriber(p, name, direct=True)
        for p in sorted(sub.patterns - want):
            self._undeclare_subscriber(p, name)
        sub.patterns = want

    def received_on(self, endpoint: str, robot: str = "*") -> int:
        """Bytes of the publications our subscription to `robot`'s `endpoint` handled."""
        sub = self._subscriptions.get(f"{robot}/{endpoint}")
        return sub.received if sub is not None else 0

    def subscription_for(self, key: str) -> str | None:
        """The name of our subscription that `key` falls under (None: none)."""
        return next((n for n, s in self._subscriptions.items() if keys.matches(s.pattern, key)
                     or s.patterns is not None and _under(s.pattern, key)), None)

    def served_endpoints(self) -> list[str]:
        """The endpoints this robot serves."""
        return sorted(self._services)

    def spin_once(self, timeout: float | None = 0.1) -> bool:
        """Handle at most one incoming query or publication; return whether one was handled
        on this thread (queries of inline endpoints may be handled meanwhile, elsewhere)."""
        inline = self._inline_on  # read once: release and acquire must pair
        work = self.work
        t0 = time.perf_counter()
        if inline:
            self._busy.release()  # inline handlers may run while we wait
        try:
            item = self._inbox.get(timeout=timeout)
        except queue.Empty:
            item = None
        finally:
            if inline:
                self._busy.acquire()  # and never beside what this thread does next
        t1 = time.perf_counter()
        work["idle_s"] += t1 - t0
        if self._inline_failure is not None:
            failure, self._inline_failure = self._inline_failure, None
            raise failure
        if item is None:
            return False
        if isinstance(item, IncomingSample):
            self._deliver(item)
            work["sample_s"] += time.perf_counter() - t1
        elif isinstance(item, IncomingReply):
            self._answered(item)
            work["reply_s"] += time.perf_counter() - t1
        else:
            self._handle(item)
            work["query_s"] += time.perf_counter() - t1
        return True

    def _deliver(self, s: IncomingSample) -> None:
        """One publication to its subscription's handler; refused ones are only counted."""
        sub = self._subscriptions.get(s.subscription)
        if sub is None or s.key.split("/", 3)[2:3] == [self.robot]:
            return  # not ours to handle, or our own publication looped back: not received
        if sub.patterns is not None:  # followed: once, though it matched two of its patterns
            who = s.key.split("/", 3)[2]
            if self._followed.get(who) == s.payload:
                return
            self._followed[who] = s.payload
        try:
            env, body = decode(s.payload, run=self.run, accept=sub.accept,
                               max_bytes=self.max_bytes)
        except ProtocolError:
            self.ledger.on_receive(s.payload, stage=None)
            return
        if env.src == self.robot:
            return  # our own publication, looped back by the transport: not received
        if env.dst not in (keys.EVERYONE, self.robot):
            self.ledger.on_receive(s.payload, stage=None)
            return
        # A publication speaks for the robot of its key (the hub lets only that identity put
        # there), so a sender claiming another id forged it; and only the run's members
        # publish to it. Either is refused before any handler sees it.
        if env.src != s.key.split("/", 3)[2]:
            self.ledger.on_rejected(s.payload, "sender is not the key's robot")
            return
        if self.members is not None and env.src not in self.members:
            self.ledger.on_rejected(s.payload, "sender is not a member of the run")
            return
        self.ledger.on_receive(s.payload, stage=env.stage)
        self.ledger.on_input(env.src, env.seq)
        sub.received += len(s.payload)
        if sub.patterns is not None:
            sub.handler(env, body, s.key)  # type: ignore[call-arg]
        else:
            sub.handler(env, body)  # type: ignore[call-arg]

    def _handle(self, q: IncomingQuery) -> None:
        service = self._services[q.endpoint]
        src, stage = "unknown", 0
        try:
            env, body = decode_as(q.payload, service.body, run=self.run, dst=self.robot,
                                  accept=service.accept, max_bytes=self.max_bytes)
        except ProtocolError as e:
            if e.code != "too_large":
                src, stage = _best_effort_origin(q.payload)
            if self._apart(q.endpoint, src):
                return self._answer_apart(q, Error(code=e.code, detail=e.detail[:2000]), src,
                                          stage)
            self.ledger.on_receive(q.payload, stage=None)
            reply: Body = Error(code=e.code, detail=e.detail[:2000])
        else:
            src, stage = env.src, env.stage
            if q.endpoint == keys.CONTROL and not keys.is_supervisor(src):
                return self._answer_apart(q, Error(code="forbidden", detail=(
                    f"{src!r} may not use control: it is the supervisors'")), src, stage,
                    rejected="control from a non-supervisor")
            if self._apart(q.endpoint, src):
                return self._answer_apart(q, _answer(service, env, body), src, stage)
            self.ledger.on_receive(q.payload, stage=env.stage)
            self.ledger.on_input(env.src, env.seq)
            reply = _answer(service, env, body)
        payload, _, record = self._outgoing(q.key, reply, src, stage)
        try:
            q.respond(payload)  # the reply leaves first; the ledger logs it after
        finally:
            record()

    def _apart(self, endpoint: str, src: str) -> bool:
        """Status queries, and requests from outside the run's members, are kept apart."""
        return endpoint == keys.STATUS or (self.members is not None and src not in self.members)

    def _answer_apart(self, q: IncomingQuery, reply: Body, src: str, stage: int,
                      rejected: str = "") -> None:
        """Reply outside the books: own sequence numbers, never logged; counted in `outside`,
        or (a refused request, whose handler never ran) as `rejected` for that reason."""
        payload = encode(reply, run=self.run, src=self.robot, dst=src,
                         seq=next(self._outside_seq), stage=stage, t=time.time_ns())
        try:
            q.respond(payload)
        finally:
            if rejected:
                self.ledger.on_rejected(q.payload, rejected)
            else:
                self.ledger.on_outside(q.payload, payload)


def _answer(service: _Service, env: Envelope, body: Body) -> Body:
    """The handler's reply, or the typed error it raised (a failing handler never dies)."""
    try:
        return service.handler(env, body)
    except ProtocolError as e:
        return Error(code=e.code if e.code != "unavailable" else "internal",
                     detail=e.detail[:2000])
    except Exception as e:  # noqa: BLE001 - a failing handler answers, never dies
        return Error(code="internal", detail=f"{type(e).__name__}: {e}"[:2000])


def _under(prefix: str, key: str) -> bool:
    """Whether `key` extends the key expression `prefix` (Bus.follow: a publication handled
    under a pattern the subscription has since left, as a replay feeds it)."""
    head = key.split("/")[:len(prefix.split("/"))]
    return len(key.split("/")) > len(head) and keys.matches(prefix, "/".join(head))


_header = msgspec.msgpack.Decoder(Envelope)


def envelope_origin(payload: bytes) -> tuple[str, int] | None:
    """(sender, seq) of a message, read from its envelope header (None if unreadable)."""
    try:
        env = _header.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    return env.src, env.seq


def _best_effort_origin(payload: bytes) -> tuple[str, int]:
    """Sender and stage of a refused message when the envelope itself is readable."""
    try:
        v = msgspec.msgpack.decode(payload)
        if isinstance(v, list) and len(v) >= 7:
            src = v[3] if isinstance(v[3], str) and keys.ID_RE.match(v[3]) else "unknown"
            # type() rather than isinstance: a msgpack bool is a Python int too.
            stage = v[6] if type(v[6]) is int and 0 <= v[6] <= 1000 else 0
            return src, stage
    except Exception:  # noqa: BLE001 - garbage in, "unknown" out
        pass
    return "unknown", 0
