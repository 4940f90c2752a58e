"""`fleet export --json`: JSON messages with a JSON Schema per kind, read back and validated."""

from __future__ import annotations

import base64
import json
import subprocess
import sys

import jsonschema
import pytest
from mcap.reader import make_reader

from protocol.envelope import decode
from protocol.messages import REGISTRY
from recordings.json_export import export_json, from_json, schema
from recordings.mcap_io import read_messages
from tests.helpers.view import GOLDEN


def _read(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        return list(reader.iter_messages(log_time_order=True)), summary, meta


@pytest.mark.parametrize("name", ["ccl_small", "dsi_small"])
def test_every_message_validates_against_its_kinds_schema(tmp_path, name):
    out = tmp_path / "x.mcap"
    info = export_json(GOLDEN / f"{name}.mcap", out)
    original, meta, _ = read_messages(GOLDEN / f"{name}.mcap")
    msgs, summary, out_meta = _read(out)
    assert len(msgs) == len(original) == info["messages"] and info["undecodable"] == 0
    assert out_meta == meta  # metadata records copied
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    validators = {}
    for (sch, ch, m), rec in zip(msgs, sorted(original, key=lambda r: r.log_time), strict=True):
        doc = json.loads(m.data)
        if sch.id not in validators:
            s = json.loads(sch.data)
            jsonschema.Draft202012Validator.check_schema(s)
            validators[sch.id] = jsonschema.Draft202012Validator(s)
        validators[sch.id].validate(doc)
        assert sch.name == doc["kind"] and ch.topic == f"{rec.topic}/{doc['kind']}"
        assert (m.log_time, m.publish_time, m.sequence) == (rec.log_time, rec.publish_time,
                                                            rec.sequence)
        # The same message: re-encoded from its JSON it is the recorded msgpack byte for byte.
        assert from_json(m.data) == rec.data
        env, _ = decode(rec.data)
        assert doc["t"] == {"sec": env.t // 10**9, "nsec": env.t % 10**9}  # Foxglove's time


def test_bytes_are_base64_and_schemas_are_not_vacuous(tmp_path):
    out = tmp_path / "x.mcap"
    export_json(GOLDEN / "ccl_small.mcap", out)
    msgs, _, _ = _read(out)
    sch, _, m = next(x for x in msgs if x[0].name == "program.pseudo")
    doc, s = json.loads(m.data), json.loads(sch.data)
    x = doc["body"]["pseudo"]["khot"]["x"]
    original = next(r for r in read_messages(GOLDEN / "ccl_small.mcap")[0]
                    if (r.log_time, r.sequence) == (m.log_time, m.sequence))
    _, body = decode(original.data)
    assert base64.b64decode(x) == body.pseudo.khot.x
    v = jsonschema.Draft202012Validator(s)
    for broken in ({**doc, "kind": "cpm.reply"}, {**doc, "extra": 1},
                   {**doc, "body": {**doc["body"], "queries": "many"}},
                   {k: val for k, val in doc.items() if k != "seq"}):
        assert not v.is_valid(broken)


def test_every_registered_kind_has_a_derived_schema():
    for kind in REGISTRY:
        s = schema(kind)
        jsonschema.Draft202012Validator.check_schema(s)
        assert s["title"] == kind


def fleet(*args):
    return subprocess.run([sys.executable, "-m", "fleet.cli.main", *args], capture_output=True,
                          text=True, timeout=120)


def _one_line_error(proc):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    return lines[0]


@pytest.mark.parametrize("cmd", ["view", "export"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, cmd):
    extra = ["--json"] if cmd == "export" else []
    good = GOLDEN / "ccl_small.mcap"
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(good.read_bytes()[:4000])
    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap file\n")
    exists = tmp_path / "exists.out"
    exists.write_text("keep me")
    cases = {
        "No such file": [str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "a.out")],
        "truncated": [str(trunc), "-o", str(tmp_path / "b.out")],
        "not an MCAP file": [str(junk), "-o", str(tmp_path / "c.out")],
        "is the input": [str(good), "-o", str(good)],
        "exists": [str(good), "-o", str(exists)],
    }
    for what, args in cases.items():
        line = _one_line_error(fleet(cmd, *args, *extra))
        assert what in line, line
    assert exists.read_text() == "keep me"
    assert not any((tmp_path / f).exists() for f in ("a.out", "b.out", "c.out"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists.out", "junk.mcap",
                                                          "trunc.mcap"]


def test_export_cli_writes_the_file(tmp_path):
    out = tmp_path / "foxglove.mcap"
    proc = fleet("export", str(GOLDEN / "dsi_small.mcap"), "--json", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "42 JSON messages" in proc.stderr and out.exists()
