"""A fleet.mcap re-encoded as JSON with a JSON Schema per message kind (opens in Foxglove).

The fleet's own MCAP holds msgpack without schemas. The export holds the same messages, in
the same order and with the same times and sequence numbers, as JSON objects
`{v, kind, run, src, dst, seq, stage, t, body}`; `bytes` fields are base64 strings. Each
(key expression, kind) pair is one channel, topic `<key>/<kind>`, message encoding `json`,
with the kind's schema (encoding `jsonschema`), which is derived from the protocol's msgspec
body struct — never written by hand — so it cannot drift from the protocol. Messages that do
not decode keep their bytes (base64) on the topic `<key>/undecodable`. Metadata records are
copied.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec
from mcap.writer import CompressionType, Writer

import protocol
from protocol.envelope import Envelope, ProtocolError, decode
from protocol.messages import REGISTRY, Body
from recordings.fleet_file import open_recording

PROFILE = "ccl-fleet-json"
UNDECODABLE = "undecodable"
_message_types: dict[str, type[msgspec.Struct]] = {}


def message_type(kind: str) -> type[msgspec.Struct]:
    """The JSON form of a kind's message: the envelope's fields with the body typed."""
    if kind not in _message_types:
        body = REGISTRY[kind]
        fields = [(f.name, body if f.name == "body" else f.type)
                  for f in msgspec.structs.fields(Envelope)]
        _message_types[kind] = msgspec.defstruct(f"{body.__name__}Message", fields,
                                                 forbid_unknown_fields=True,
                                                 module=__name__)
    return _message_types[kind]


def schema(kind: str) -> dict[str, Any]:
    """JSON Schema (2020-12) of one kind's JSON message, from the msgspec structs."""
    s = msgspec.json.schema(message_type(kind))
    root = s["$defs"][s["$ref"].split("/")[-1]]
    root["properties"]["kind"] = {"const": kind, "type": "string"}
    root["properties"]["v"] = {"const": protocol.PROTOCOL_VERSION, "type": "integer"}
    root["description"] = (f"{kind}: {(REGISTRY[kind].__doc__ or '').strip().splitlines()[0]}"
                           if REGISTRY[kind].__doc__ else kind)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": kind, **s}


def undecodable_schema() -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": UNDECODABLE,
            "type": "object", "required": ["error", "data"], "additionalProperties": False,
            "properties": {"error": {"type": "string"},
                           "data": {"type": "string", "contentEncoding": "base64"}}}


def to_json(data: bytes) -> tuple[str, bytes]:
    """(kind, JSON bytes) of one recorded payload; kind UNDECODABLE when it does not decode."""
    try:
        env, body = decode(data, max_bytes=max(len(data), 1))
    except ProtocolError as e:
        return UNDECODABLE, msgspec.json.encode({"error": str(e)[:500], "data": data})
    fields = {f: getattr(env, f) for f in env.__struct_fields__ if f != "body"}
    return env.kind, msgspec.json.encode(message_type(env.kind)(**fields, body=body))


def export_json(src: str | Path, out: str | Path) -> dict[str, int]:
    """Write the JSON export of `src` to `out`; return counts of messages, channels, schemas."""
    rec = open_recording(src)
    counts = {"messages": 0, "undecodable": 0}
    with open(out, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile=PROFILE, library="ccl-fleet json export")
        schemas: dict[str, int] = {}
        channels: dict[tuple[str, str], int] = {}
        for m in rec.messages:
            kind, payload = to_json(m.data)
            if kind not in schemas:
                s = undecodable_schema() if kind == UNDECODABLE else schema(kind)
                schemas[kind] = w.register_schema(kind, "jsonschema", json.dumps(s).encode())
            if (m.topic, kind) not in channels:
                channels[(m.topic, kind)] = w.register_channel(f"{m.topic}/{kind}", "json",
                                                               schemas[kind])
            w.add_message(channels[(m.topic, kind)], m.log_time, payload, m.publish_time,
                          m.sequence)
            counts["messages"] += 1
            counts["undecodable"] += kind == UNDECODABLE
        for name, data in rec.metadata.items():
            w.add_metadata(name, data)
        w.finish()
    counts.update(channels=len(channels), schemas=len(schemas))
    return counts


__all__ = ["Body", "export_json", "message_type", "schema", "to_json"]
