"""What Foxglove (and Lichtblick) make of a JSON-schema MCAP channel, re-implemented in Python.

The rules are those of `parseJsonSchema` in the open-source `packages/mcap-support` of
foxglove/studio and lichtblick-suite/lichtblick (read there, re-written here): an object root
with `properties`, every nested object likewise; a field is a boolean, a string (plain, or
`contentEncoding: base64`: bytes), a number or integer (float64), a nested object, or an array
of booleans, plain strings, numbers or objects; `oneOf` only of numeric `const`s (an enum).
Anything else — a `$ref`, `anyOf`, a `type` list, `null`, an array of arrays, an object without
`properties` (a free-keyed map) — throws, and the channel does not open. Python's `jsonschema`
accepting a schema says nothing about this. Values are read with JavaScript's `JSON.parse`,
which rounds integers above 2^53.
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

JS_SAFE = 2**53


class FoxgloveSchemaError(ValueError):
    """What Foxglove's parser throws on a schema (its message, as it words it)."""


def parse_json_schema(schema: dict[str, Any], type_name: str) -> dict[str, list[dict]]:
    """The datatypes Foxglove builds from a channel's schema (type name -> field list), or
    FoxgloveSchemaError where Foxglove's parser throws."""
    datatypes: dict[str, list[dict]] = {}

    def fields_of(s: dict[str, Any], name: str, path: list[str]) -> None:
        if s.get("type") != "object":
            raise FoxgloveSchemaError(f'Expected "type": "object" for schema {name}, got '
                                      f"{json.dumps(s.get('type'))}")
        props = s.get("properties")
        if not isinstance(props, dict):  # Object.entries(undefined) throws a TypeError
            raise FoxgloveSchemaError(f"{name}: no properties (cannot convert undefined)")
        out: list[dict] = []
        for field, fs in props.items():
            where = ".".join([*path, field])
            if isinstance(fs.get("oneOf"), list):
                if all(isinstance(a.get("const"), int | float) for a in fs["oneOf"]):
                    out.append({"name": field, "type": "uint32"})
                    continue
                raise FoxgloveSchemaError(f"Unsupported type for {where}: oneOf alternatives "
                                          "must have number values")
            t = fs.get("type")
            if t == "boolean":
                out.append({"name": field, "type": "bool"})
            elif t == "string":
                enc = fs.get("contentEncoding")
                if enc not in (None, "base64"):
                    raise FoxgloveSchemaError(f"Unsupported contentEncoding {enc!r} in {where}")
                out.append({"name": field, "type": "uint8" if enc else "string",
                            "isArray": bool(enc)})
            elif t in ("number", "integer"):
                out.append({"name": field, "type": "float64"})
            elif t == "object":
                fields_of(fs, f"{name}.{field}", [*path, field])
                out.append({"name": field, "type": f"{name}.{field}", "isComplex": True})
            elif t == "array":
                items = fs.get("items") or {}
                it = items.get("type")
                if it == "string" and items.get("contentEncoding") is not None:
                    raise FoxgloveSchemaError(f"Unsupported contentEncoding for array item "
                                              f"{where}")
                if it in ("boolean", "string", "number", "integer"):
                    out.append({"name": field, "type": it, "isArray": True})
                elif it == "object":
                    fields_of(items, f"{name}.{field}", [*path, field])
                    out.append({"name": field, "type": f"{name}.{field}", "isComplex": True,
                                "isArray": True})
                else:
                    raise FoxgloveSchemaError(f"Unsupported type {json.dumps(it)} for array "
                                              f"item {where}")
            else:
                raise FoxgloveSchemaError(f"Unsupported type {json.dumps(t)} for {where}")
        datatypes[name] = out

    fields_of(schema, type_name, [])
    return datatypes


def check_value(schema: dict[str, Any], value: Any, path: str = "") -> None:
    """What Foxglove's post-processing of a parsed message does (base64 fields decoded into
    bytes, nested objects and arrays of objects walked), and JSON.parse's rounding: an
    integer above 2^53 anywhere is an error."""
    if isinstance(value, bool) or value is None:
        return
    if isinstance(value, int) and abs(value) > JS_SAFE:
        raise FoxgloveSchemaError(f"{path}: integer {value} above 2^53 (JSON.parse rounds it)")
    t = schema.get("type")
    if isinstance(value, str) and schema.get("contentEncoding") == "base64":
        try:
            base64.b64decode(value, validate=True)
        except binascii.Error as e:
            raise FoxgloveSchemaError(f"Failed to decode base64 data for {path}: {e}") from None
    elif isinstance(value, dict):
        props = schema.get("properties") or {}
        for k, v in value.items():
            check_value(props.get(k, {}), v, f"{path}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            check_value(schema.get("items") or {} if t == "array" else {}, v, f"{path}[{i}]")


def channels(path: str | Path) -> Iterator[tuple[str, str, dict[str, Any], list[bytes]]]:
    """(topic, schema name, schema, message payloads) of every channel of an export."""
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        data: dict[int, list[bytes]] = {cid: [] for cid in summary.channels}
        for _s, ch, m in reader.iter_messages():
            data[ch.id].append(m.data)
    for cid, ch in summary.channels.items():
        sch = summary.schemas[ch.schema_id]
        assert sch.encoding == "jsonschema" and ch.message_encoding == "json", ch.topic
        yield ch.topic, sch.name, json.loads(sch.data), data[cid]


def check_export(path: str | Path) -> int:
    """Every channel of an export opened as Foxglove would: its schema parsed, every message
    read with Foxglove's rules; the number of messages checked."""
    n = 0
    for topic, name, schema, payloads in channels(path):
        try:
            parse_json_schema(schema, name)
            for p in payloads:
                check_value(schema, json.loads(p), name)
                n += 1
        except FoxgloveSchemaError as e:
            raise FoxgloveSchemaError(f"{topic}: {e}") from None
    return n
