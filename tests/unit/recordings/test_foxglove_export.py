"""`fleet export --json` opens in Foxglove: every channel's schema passes Foxglove's own parser
rules (tests/helpers/foxglove.py, after mcap-support's parseJsonSchema) and no message holds
an integer JavaScript would round. The exports of a living fleet and of a sweep are checked by
tests/process/test_run_tables.py, on runs of their own."""

from __future__ import annotations

import json
import re

import msgspec
import pytest

from protocol.messages import REGISTRY
from recordings.json_export import export_json, message_type, schema, undecodable_schema
from tests.helpers.foxglove import (
    FoxgloveSchemaError,
    channels,
    check_export,
    check_value,
    parse_json_schema,
)
from tests.helpers.view import GOLDEN


@pytest.mark.parametrize("kind", sorted(REGISTRY))
def test_every_kinds_schema_is_one_foxglove_reads(kind):
    s = schema(kind)
    types = parse_json_schema(s, kind)
    assert {f["name"] for f in types[kind]} == {"v", "kind", "run", "src", "dst", "seq",
                                                "stage", "t", "body"}
    assert "$ref" not in json.dumps(s) and "anyOf" not in json.dumps(s)
    assert types[f"{kind}.t"] == [{"name": "sec", "type": "float64"},
                                  {"name": "nsec", "type": "float64"}]


def test_the_undecodable_channel_reads_too():
    assert parse_json_schema(undecodable_schema(), "undecodable")["undecodable"][1] == {
        "name": "data", "type": "uint8", "isArray": True}


@pytest.mark.parametrize("name", ["ccl_small", "dsi_small"])
def test_every_channel_of_the_golden_exports_opens(tmp_path, name):
    out = tmp_path / "x.mcap"
    info = export_json(GOLDEN / f"{name}.mcap", out)
    assert check_export(out) == info["messages"] > 0


def test_seeds_are_strings_times_are_sec_nsec_maps_are_pairs(tmp_path):
    ccl, dsi = tmp_path / "ccl.mcap", tmp_path / "dsi.mcap"
    export_json(GOLDEN / "ccl_small.mcap", ccl)
    export_json(GOLDEN / "dsi_small.mcap", dsi)
    query = next(json.loads(p[0]) for _t, name, _s, p in channels(ccl) if name == "program.query")
    assert isinstance(query["body"]["request"]["seed"], str)
    assert set(query["t"]) == {"sec", "nsec"} and query["t"]["sec"] > 1_600_000_000
    ev = next(json.loads(p[0]) for _t, name, _s, p in channels(dsi)
              if name == "control.dsi_eval_report")
    pairs = ev["body"]["class_correct"]
    assert pairs and all(set(p) == {"key", "value"} and isinstance(p["key"], int)
                         for p in pairs)
    assert sum(p["value"] for p in ev["body"]["class_total"]) == ev["body"]["test_samples"]


def test_the_rules_have_teeth():
    """The schemas the export used to write (msgspec's own) and each construct Foxglove cannot
    read are refused, as Foxglove refuses them."""
    old = {"$schema": "x", **msgspec.json.schema(message_type("program.query"))}
    with pytest.raises(FoxgloveSchemaError, match='Expected "type": "object"'):
        parse_json_schema(old, "program.query")
    obj = {"type": "object", "properties": {}}
    for bad, says in (
            ({"anyOf": [{"type": "integer"}, {"type": "null"}]}, "Unsupported type null"),
            ({"type": ["string", "null"]}, "Unsupported type"),
            ({"type": "object", "additionalProperties": {"type": "integer"}}, "no properties"),
            ({"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
             'Unsupported type "array" for array item'),
            ({"oneOf": [{"const": "a"}]}, "oneOf alternatives must have number values"),
            ({"type": "string", "contentEncoding": "hex"}, "Unsupported contentEncoding"),
            ({"$ref": "#/$defs/X"}, "Unsupported type null")):
        with pytest.raises(FoxgloveSchemaError, match=re.escape(says)):
            parse_json_schema({**obj, "properties": {"f": bad}}, "T")
    with pytest.raises(FoxgloveSchemaError, match="above 2"):
        check_value({"type": "object", "properties": {"t": {"type": "integer"}}},
                    {"t": 1_766_400_000_000_000_000}, "m")
    with pytest.raises(FoxgloveSchemaError, match="base64"):
        check_value({"type": "string", "contentEncoding": "base64"}, "not base64!", "m.x")
