"""The versioned envelope and its codec: the whole message lives in one msgpack payload."""

from __future__ import annotations

import re
from typing import Annotated, Generic, TypeVar

import msgspec
from msgspec import Meta

from protocol import PROTOCOL_VERSION, keys
from protocol.messages import KIND_OF, REGISTRY, Body

# Receivers refuse anything larger before decoding it (a 100-class, N=100 answer is ~1 MB).
DEFAULT_MAX_BYTES = 16 * 1024 * 1024


class Envelope(msgspec.Struct, array_like=True, frozen=True):
    """msgpack array `[v, kind, run, src, dst, seq, stage, t, body]` (see docs/protocol.md)."""

    v: int  # protocol version
    kind: str  # message kind, a key of protocol.messages.REGISTRY
    run: str  # run id; also the second segment of every key expression
    src: str  # sender robot id
    dst: str  # receiver robot id
    seq: Annotated[int, Meta(ge=0)]  # per-sender sequence number, from 0, +1 per message
    stage: Annotated[int, Meta(ge=0)]  # experiment stage (0 = set-up, i = i-th encounter)
    t: Annotated[int, Meta(ge=0)]  # send time, ns (the only field that differs between runs)
    body: msgspec.Raw  # the kind's body, an embedded msgpack map


B = TypeVar("B")


class TypedEnvelope(Envelope, Generic[B]):
    """An Envelope decoded together with its body (`decode_as`): `body` is the typed body."""

    body: B  # type: ignore[assignment]  # the same field, typed instead of msgspec.Raw


class ProtocolError(Exception):
    """A message that must be refused; `code` is one of protocol.messages.ERROR_CODES."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


_encoder = msgspec.msgpack.Encoder()
# Robot ids already found valid: a fleet has a handful, and checking them again with the
# regular expression on every message costs more than the rest of the envelope's checks.
# Bounded, so that a stream of distinct (fuzzed) ids cannot grow it without end.
_valid_ids: set[str] = set()
_MAX_CACHED_IDS = 4096
_env_decoder = msgspec.msgpack.Decoder(Envelope)
_FIELDS = Envelope.__struct_fields__
_AT_INDEX = re.compile(r"`\$\[(\d)\]`")


def _name_fields(message: str) -> str:
    """msgspec says `$[5]`; the docs say `seq`: name the envelope field too."""
    return _AT_INDEX.sub(lambda mt: f"`$[{mt[1]}]` ({_FIELDS[int(mt[1])]})"
                         if int(mt[1]) < len(_FIELDS) else mt[0], message)
_body_decoders: dict[type[Body], msgspec.msgpack.Decoder] = {}
_typed_decoders: dict[type[Body], tuple[str, msgspec.msgpack.Decoder]] = {}


def encode(
    body: Body, *, run: str, src: str, dst: str, seq: int, stage: int, t: int
) -> bytes:
    """Serialise one message; the kind follows from the body's type."""
    return encode_with_kind(body, run, src, dst, seq, stage, t)[0]


def encode_with_kind(body: Body, run: str, src: str, dst: str, seq: int, stage: int,
                     t: int) -> tuple[bytes, str]:
    """`encode`, positional, also returning the kind (the bus's per-message path).

    One msgpack pass over `[v, kind, run, src, dst, seq, stage, t, body]`: the same bytes as
    the Envelope struct with the body encoded separately and embedded
    (tests/unit/bus_sim/test_bus_hotpath.py and the golden recordings pin them).
    """
    kind = KIND_OF.get(type(body))
    if kind is None:
        raise TypeError(f"{type(body).__name__} is not a registered message body")
    return _encoder.encode([PROTOCOL_VERSION, kind, run, src, dst, seq, stage, t, body]), kind


def _check_header(env: Envelope, run: str | None, dst: str | None) -> None:
    """The envelope's ids, version, run and receiver, as `decode` and `decode_as` check them."""
    for what, rid in (("sender", env.src), ("receiver", env.dst)):
        if rid in _valid_ids:
            continue
        try:
            keys.check_id(rid, what)  # ids end up in keys, ledgers and dedup tables
        except ValueError as e:
            raise ProtocolError("malformed", str(e)[:200]) from None
        if len(_valid_ids) < _MAX_CACHED_IDS:
            _valid_ids.add(rid)
    if env.v != PROTOCOL_VERSION:
        raise ProtocolError("bad_version", f"version {env.v}, expected {PROTOCOL_VERSION}")
    if run is not None and env.run != run:
        raise ProtocolError("wrong_run", f"run {env.run!r}, expected {run!r}")
    if dst is not None and env.dst != dst:
        raise ProtocolError("wrong_receiver", f"addressed to {env.dst!r}, not {dst!r}")


def decode(
    payload: bytes,
    *,
    run: str | None = None,
    dst: str | None = None,
    accept: frozenset[str] | set[str] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> tuple[Envelope, Body]:
    """Parse and validate one message, or raise ProtocolError naming what is wrong."""
    if len(payload) > max_bytes:
        raise ProtocolError("too_large", f"{len(payload)} bytes > limit {max_bytes}")
    try:
        env = _env_decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise ProtocolError("malformed", f"not a protocol envelope: {_name_fields(str(e))}") \
            from None
    _check_header(env, run, dst)
    cls = REGISTRY.get(env.kind)
    if cls is None:
        raise ProtocolError("unknown_kind", f"unknown message kind {env.kind[:64]!r}")
    if accept is not None and env.kind not in accept:
        raise ProtocolError("unexpected_kind", f"kind {env.kind!r} not accepted here")
    dec = _body_decoders.get(cls)
    if dec is None:
        dec = _body_decoders[cls] = msgspec.msgpack.Decoder(cls)
    try:
        body = dec.decode(env.body)
    except (msgspec.DecodeError, msgspec.ValidationError) as e:
        raise ProtocolError("invalid_body", f"{env.kind}: {e}") from None
    return env, body


def decode_as(
    payload: bytes,
    cls: type[Body] | None,
    *,
    run: str,
    dst: str,
    accept: frozenset[str] | set[str] | None = None,
    max_bytes: int = DEFAULT_MAX_BYTES,
) -> tuple[Envelope, Body]:
    """`decode` of a message expected to carry a `cls` body (None: no guess).

    One msgpack pass over envelope and body instead of two; the result is only taken when
    every check of `decode` passes on it, so anything else (another kind, a refusal) goes
    through `decode`, whose results and errors are the answer. The bus's per-message path:
    a server knows the kind its endpoint accepts, a client the kind its peer answered last.
    """
    if cls is not None and len(payload) <= max_bytes:
        typed = _typed_decoders.get(cls)
        if typed is None:
            typed = _typed_decoders[cls] = (KIND_OF[cls],
                                            msgspec.msgpack.Decoder(TypedEnvelope[cls]))
        kind, dec = typed
        try:
            env = dec.decode(payload)
            if env.kind == kind and (accept is None or kind in accept):
                _check_header(env, run, dst)
                return env, env.body
        except (msgspec.DecodeError, msgspec.ValidationError, ProtocolError):
            pass  # refused or another kind: `decode` says how
    return decode(payload, run=run, dst=dst, accept=accept, max_bytes=max_bytes)
