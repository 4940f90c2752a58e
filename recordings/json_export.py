"""A fleet.mcap re-encoded as JSON with a JSON Schema per message kind (opens in Foxglove).

The fleet's own MCAP holds msgpack without schemas. The export holds the same messages, in
the same order and with the same times and sequence numbers, as JSON objects
`{v, kind, run, src, dst, seq, stage, t, body}`. Each (key expression, kind) pair is one
channel, topic `<key>/<kind>`, message encoding `json`, with the kind's schema (encoding
`jsonschema`), derived from the protocol's msgspec body struct — never written by hand — so
it cannot drift from the protocol. Messages that do not decode keep their bytes (base64) on
the topic `<key>/undecodable`. Metadata records are copied.

The JSON is shaped for Foxglove's schema parser (`parseJsonSchema` of the open-source
`mcap-support` package that Foxglove and Lichtblick use), which reads only an object root
with `properties`, every nested object likewise, no `$ref`, no `anyOf` and no free-keyed
maps, and for JavaScript's `JSON.parse`, which rounds integers above 2^53:

- the envelope's `t` (nanoseconds) is Foxglove's time, `{"sec", "nsec"}`;
- an integer that may exceed 2^53 (a seed, a field bounded above 2^53) is a decimal string;
- `bytes` are base64 strings (`contentEncoding: base64`: Foxglove shows them as bytes);
- an optional field (`X | None`) is left out when it is None;
- a union of several types is an object with one property per alternative, exactly one set;
- a map (`{int: int}`, say) is an array of `{"key", "value"}` objects;
- a list of lists is an array of `{"items": [...]}` objects.

`from_json` undoes all of it: the recorded msgpack is rebuilt from the JSON byte for byte.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import msgspec
import msgspec.inspect as mi
from mcap.writer import CompressionType, Writer

import protocol
from protocol.envelope import Envelope, ProtocolError, decode, encode
from protocol.messages import REGISTRY, Body
from recordings.fleet_file import EXPORT_PROFILE, open_recording

PROFILE = EXPORT_PROFILE
UNDECODABLE = "undecodable"
SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
JS_SAFE = 2**53  # JSON.parse keeps integers exactly up to here
AS_STRING = frozenset({"seed"})  # integer fields that are ids, not quantities: strings
_message_types: dict[str, type[msgspec.Struct]] = {}
TIME = {"type": "object", "description": "Foxglove time: seconds and nanoseconds",
        "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        "required": ["sec", "nsec"], "additionalProperties": False}


def message_type(kind: str) -> type[msgspec.Struct]:
    """The envelope's fields with the body typed: the message a kind's JSON holds."""
    if kind not in _message_types:
        body = REGISTRY[kind]
        fields = [(f.name, body if f.name == "body" else f.type)
                  for f in msgspec.structs.fields(Envelope)]
        _message_types[kind] = msgspec.defstruct(f"{body.__name__}Message", fields,
                                                 forbid_unknown_fields=True,
                                                 module=__name__)
    return _message_types[kind]


def _unwrap(t: mi.Type) -> tuple[mi.Type, str]:
    """The type under msgspec's `Meta` annotations, and their description."""
    desc = ""
    while isinstance(t, mi.Metadata):
        desc = desc or str((t.extra_json_schema or {}).get("description", ""))
        t = t.type
    return t, desc


def _alternatives(t: mi.UnionType) -> tuple[list[mi.Type], bool]:
    """A union's non-None types, and whether None is one of them."""
    alts = [a for a in t.types if not isinstance(_unwrap(a)[0], mi.NoneType)]
    return alts, len(alts) < len(t.types)


def _label(t: mi.Type) -> str:
    """The property naming one alternative of a union."""
    t = _unwrap(t)[0]
    if isinstance(t, mi.StructType):
        return t.cls.__name__
    return {mi.BoolType: "boolean", mi.IntType: "integer", mi.FloatType: "number",
            mi.StrType: "string", mi.LiteralType: "string", mi.BytesType: "bytes",
            mi.ListType: "array", mi.DictType: "map"}.get(type(t), type(t).__name__)


def _big(t: mi.IntType, name: str) -> bool:
    bound = t.le if t.le is not None else t.lt
    return name in AS_STRING or (bound is not None and bound > JS_SAFE)


_SEQUENCES = (mi.ListType, mi.VarTupleType, mi.SetType, mi.FrozenSetType)


def fox_schema(t: mi.Type, name: str = "") -> dict[str, Any]:
    """The JSON Schema of a value of type `t` in its Foxglove shape (module docstring)."""
    t, desc = _unwrap(t)
    out: dict[str, Any]
    if isinstance(t, mi.StructType):
        props, required = {}, []
        for f in t.fields:
            ft = _unwrap(f.type)[0]
            optional = isinstance(ft, mi.UnionType) and _alternatives(ft)[1]
            props[f.encode_name] = fox_schema(f.type, f.encode_name)
            if f.required and not optional:
                required.append(f.encode_name)
        out = {"type": "object", "properties": props, "required": required,
               "additionalProperties": False}
        if t.cls.__doc__:
            out["description"] = t.cls.__doc__.strip().splitlines()[0]
    elif isinstance(t, mi.UnionType):
        alts, _ = _alternatives(t)
        if len(alts) == 1:
            return fox_schema(alts[0], name)
        out = {"type": "object", "description": "one of: " + ", ".join(map(_label, alts)),
               "properties": {_label(a): fox_schema(a, name) for a in alts},
               "minProperties": 1, "maxProperties": 1, "additionalProperties": False}
    elif isinstance(t, mi.BoolType):
        out = {"type": "boolean"}
    elif isinstance(t, mi.IntType):
        out = ({"type": "string", "pattern": "^-?[0-9]+$",
                "description": "an integer, as a decimal string (it may exceed 2^53)"}
               if _big(t, name) else {"type": "integer"})
    elif isinstance(t, mi.FloatType):
        out = {"type": "number"}
    elif isinstance(t, mi.StrType):
        out = {"type": "string"}
    elif isinstance(t, mi.BytesType | mi.ByteArrayType | mi.MemoryViewType):
        out = {"type": "string", "contentEncoding": "base64"}
    elif isinstance(t, mi.LiteralType):
        kinds = {type(v) for v in t.values}
        out = {"type": "string" if kinds == {str} else "integer", "enum": list(t.values)}
    elif isinstance(t, _SEQUENCES):
        item = _unwrap(t.item_type)[0]
        items = fox_schema(t.item_type, name)
        if isinstance(item, _SEQUENCES):  # Foxglove reads no array of arrays
            items = {"type": "object", "properties": {"items": items}, "required": ["items"],
                     "additionalProperties": False}
        out = {"type": "array", "items": items}
    elif isinstance(t, mi.DictType):
        out = {"type": "array", "description": "a map, as key-value pairs",
               "items": {"type": "object", "required": ["key", "value"],
                         "additionalProperties": False,
                         "properties": {"key": fox_schema(t.key_type, name),
                                        "value": fox_schema(t.value_type, name)}}}
    else:
        raise TypeError(f"{name or 'a field'}: no Foxglove form for {t!r}")
    if desc:
        out["description"] = desc
    return out


def _pick(alts: list[mi.Type], v: Any) -> mi.Type:
    """The alternative of a union a builtin value belongs to."""
    want: tuple[type, ...]
    if isinstance(v, bool):
        want = (mi.BoolType,)
    elif isinstance(v, int):
        want = (mi.IntType, mi.LiteralType, mi.FloatType)
    elif isinstance(v, float):
        want = (mi.FloatType,)
    elif isinstance(v, str):
        want = (mi.StrType, mi.LiteralType, mi.BytesType)
    elif isinstance(v, list):
        want = (*_SEQUENCES, mi.StructType)
    else:
        want = (mi.StructType, mi.DictType)
    for a in alts:
        u = _unwrap(a)[0]
        if isinstance(u, want) and not (isinstance(u, mi.StructType) and u.tag_field
                                        and isinstance(v, dict)
                                        and v.get(u.tag_field) != u.tag):
            return a
    raise TypeError(f"no alternative of {alts!r} holds {type(v).__name__}")


def to_fox(t: mi.Type, v: Any, name: str = "") -> Any:
    """A builtin value (msgspec.to_builtins) of type `t` in its Foxglove shape."""
    t = _unwrap(t)[0]
    if isinstance(t, mi.StructType):
        if isinstance(v, list):  # an array-like struct
            v = dict(zip((f.encode_name for f in t.fields), v, strict=True))
        return {f.encode_name: to_fox(f.type, v[f.encode_name], f.encode_name)
                for f in t.fields if v.get(f.encode_name) is not None}
    if isinstance(t, mi.UnionType):
        alts, _ = _alternatives(t)
        if len(alts) == 1:
            return to_fox(alts[0], v, name)
        a = _pick(alts, v)
        return {_label(a): to_fox(a, v, name)}
    if isinstance(t, mi.IntType) and _big(t, name):
        return str(v)
    if isinstance(t, _SEQUENCES):
        nested = isinstance(_unwrap(t.item_type)[0], _SEQUENCES)
        return [{"items": to_fox(t.item_type, x, name)} if nested else
                to_fox(t.item_type, x, name) for x in v]
    if isinstance(t, mi.DictType):
        return [{"key": to_fox(t.key_type, k, name), "value": to_fox(t.value_type, x, name)}
                for k, x in v.items()]
    return v


def from_fox(t: mi.Type, v: Any, name: str = "") -> Any:
    """The builtin value a Foxglove-shaped one stands for (the inverse of `to_fox`)."""
    t = _unwrap(t)[0]
    if isinstance(t, mi.StructType):
        out = {}
        for f in t.fields:
            if f.encode_name in v:
                out[f.encode_name] = from_fox(f.type, v[f.encode_name], f.encode_name)
            else:
                ft = _unwrap(f.type)[0]
                if isinstance(ft, mi.UnionType) and _alternatives(ft)[1]:
                    out[f.encode_name] = None  # left out because it was None
        return [out[f.encode_name] for f in t.fields] if t.array_like else out
    if isinstance(t, mi.UnionType):
        alts, _ = _alternatives(t)
        if len(alts) == 1:
            return from_fox(alts[0], v, name)
        (label, x), = v.items()
        return from_fox(next(a for a in alts if _label(a) == label), x, name)
    if isinstance(t, mi.IntType) and _big(t, name):
        return int(v)
    if isinstance(t, _SEQUENCES):
        nested = isinstance(_unwrap(t.item_type)[0], _SEQUENCES)
        return [from_fox(t.item_type, x["items"] if nested else x, name) for x in v]
    if isinstance(t, mi.DictType):
        return {from_fox(t.key_type, p["key"], name): from_fox(t.value_type, p["value"], name)
                for p in v}
    return v


def _body_info(kind: str) -> mi.Type:
    return mi.type_info(REGISTRY[kind])


def schema(kind: str) -> dict[str, Any]:
    """JSON Schema (2020-12) of one kind's JSON message, in the shape Foxglove reads."""
    props: dict[str, Any] = {}
    for f in msgspec.structs.fields(Envelope):
        if f.name == "body":
            props["body"] = fox_schema(_body_info(kind), "body")
        elif f.name == "t":
            props["t"] = {**TIME, "description": "when it was sent (the envelope's t, ns)"}
        else:
            props[f.name] = fox_schema(mi.type_info(f.type), f.name)
    props["kind"] = {"const": kind, "type": "string"}
    props["v"] = {"const": protocol.PROTOCOL_VERSION, "type": "integer"}
    doc = (REGISTRY[kind].__doc__ or "").strip()
    return {"$schema": SCHEMA_DIALECT, "title": kind, "type": "object",
            "description": f"{kind}: {doc.splitlines()[0]}" if doc else kind,
            "properties": props, "required": list(props), "additionalProperties": False}


def undecodable_schema() -> dict[str, Any]:
    return {"$schema": SCHEMA_DIALECT, "title": UNDECODABLE,
            "type": "object", "required": ["error", "data"], "additionalProperties": False,
            "properties": {"error": {"type": "string"},
                           "data": {"type": "string", "contentEncoding": "base64"}}}


def to_json(data: bytes) -> tuple[str, bytes]:
    """(kind, JSON bytes) of one recorded payload; kind UNDECODABLE when it does not decode."""
    try:
        env, body = decode(data, max_bytes=max(len(data), 1))
    except ProtocolError as e:
        return UNDECODABLE, msgspec.json.encode({"error": str(e)[:500], "data": data})
    doc: dict[str, Any] = {f: getattr(env, f) for f in env.__struct_fields__ if f != "body"}
    doc["t"] = {"sec": env.t // 1_000_000_000, "nsec": env.t % 1_000_000_000}
    doc["body"] = to_fox(_body_info(env.kind), msgspec.to_builtins(body))
    return env.kind, msgspec.json.encode(doc)


def from_json(data: bytes) -> bytes:
    """The recorded msgpack payload of one exported JSON message (the inverse of to_json)."""
    doc = json.loads(data)
    kind = doc["kind"]
    msg = msgspec.json.decode(msgspec.json.encode({
        **doc, "t": doc["t"]["sec"] * 1_000_000_000 + doc["t"]["nsec"],
        "body": from_fox(_body_info(kind), doc["body"])}), type=message_type(kind))
    return encode(msg.body, run=msg.run, src=msg.src, dst=msg.dst, seq=msg.seq,
                  stage=msg.stage, t=msg.t)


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


__all__ = ["Body", "export_json", "from_json", "message_type", "schema", "to_json"]
