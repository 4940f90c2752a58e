"""Open a finished fleet.mcap for a reader (view, export, report, replay): one plain sentence
for a file that is not one, naming what the file is and what was expected."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import msgpack
from mcap.reader import make_reader

from recordings.files import RECORDING_CAP, InputFileError, open_regular, short
from recordings.mcap_io import Recorded

MCAP_MAGIC = b"\x89MCAP0\r\n"
EXPORT_PROFILE = "ccl-fleet-json"  # the MCAP profile of `fleet export --json`
EXPECTED = "expected a fleet recording (the fleet.mcap of a run folder)"
_SNIFF = 4096  # bytes read to tell what a file that is not MCAP is
_TOML_SNIFF = 2048


class BadRecording(ValueError):
    """The file is not a readable, finished fleet recording (the message says why)."""


@dataclass(frozen=True)
class Envelope:
    """The envelope fields of one recorded message (body as plain msgpack values)."""

    kind: str
    src: str
    dst: str
    seq: int
    stage: int
    t: int
    body: dict


@dataclass(frozen=True)
class FleetFile:
    metadata: dict[str, dict[str, str]]
    messages: list[Recorded]  # in log-time order, as in the file

    @property
    def run_id(self) -> str:
        return self.metadata["fleet"]["run_id"]


def unpack(data: bytes) -> Envelope | None:
    """The envelope of a recorded payload, or None when it is not one."""
    try:
        v = msgpack.unpackb(data, strict_map_key=False)
        _, kind, _, src, dst, seq, stage, t, body = v
    except (ValueError, TypeError, msgpack.UnpackException):
        return None
    if not (isinstance(kind, str) and isinstance(src, str) and isinstance(dst, str)
            and isinstance(stage, int) and isinstance(seq, int) and isinstance(t, int)):
        return None
    return Envelope(kind, src, dst, seq, stage, t, body if isinstance(body, dict) else {})


def _what_else(head: bytes, name: str) -> str:
    """What a file that does not start as MCAP is, from its first bytes."""
    if not head:
        return "an empty file"
    if name == "results.json":
        return "a run's results.json (its recording is the fleet.mcap beside it)"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "a binary file that is not MCAP"
    if text.lstrip().startswith("{"):
        return "a JSON file"
    # A few complete lines only: tomllib's cost grows with the square of a dotted key.
    lines = text[:_TOML_SNIFF].rsplit("\n", 1)[0] if len(text) > _TOML_SNIFF else text
    try:
        tomllib.loads(lines)
    except tomllib.TOMLDecodeError:
        return "a text file"
    return "a TOML file (a scenario? `fleet up FILE` runs it)"


def recording_path(path: str | Path, *, fleet_only: bool = True) -> Path:
    """The finished fleet recording `path` names — the file, or a run folder's fleet.mcap —
    or BadRecording: one sentence naming what the file is and what was expected.
    `fleet_only=False` also takes a robot's own log (`robots/<id>.mcap`, no `fleet` record)."""
    p = Path(path)
    name = short(str(p))
    if p.is_dir():
        if (p / "fleet.mcap").is_file():
            return recording_path(p / "fleet.mcap", fleet_only=fleet_only)
        merge = (" (a run whose supervisor was killed: `fleet merge` assembles it)"
                 if (p / "robots").is_dir() else "")
        raise BadRecording(f"{name}: a folder without a fleet.mcap{merge}; {EXPECTED}")
    try:
        fh = open_regular(p, RECORDING_CAP, "recording")  # never a FIFO, a device, or > 8 GiB
    except InputFileError as e:
        raise BadRecording(str(e)) from None
    with fh:
        head = fh.read(_SNIFF)
        if not head.startswith(MCAP_MAGIC):
            raise BadRecording(f"{name}: {_what_else(head, p.name)}, not an MCAP file; "
                               f"{EXPECTED}")
        fh.seek(0, 2)
        if fh.tell() < 2 * len(MCAP_MAGIC):
            raise BadRecording(f"{name}: an MCAP file cut short after its first bytes; "
                               f"{EXPECTED}")
        fh.seek(-len(MCAP_MAGIC), 2)
        if fh.read() != MCAP_MAGIC:
            raise BadRecording(f"{name}: a truncated MCAP file (its writer stopped before the "
                               "end: a robot's log of a run whose supervisor was killed is "
                               f"assembled by `fleet merge RUN`); {EXPECTED}")
        fh.seek(0)
        try:
            reader = make_reader(fh)
            profile = reader.get_header().profile
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as e:  # noqa: BLE001 - any parse failure is a broken file
            raise BadRecording(f"{name}: an unreadable MCAP file ({type(e).__name__}: "
                               f"{short(str(e), 200)}); {EXPECTED}") from None
    if profile == EXPORT_PROFILE:
        raise BadRecording(f"{name}: a JSON export (`fleet export --json`, for Foxglove), not "
                           f"the recording it was made from; {EXPECTED}")
    fleet = meta.get("fleet", {})
    if fleet_only and ("run_id" not in fleet or "scenario" not in fleet):
        raise BadRecording(f"{name}: an MCAP file without the fleet's metadata (its `fleet` "
                           f"record with the scenario and run id); {EXPECTED}")
    return p


def open_recording(path: str | Path) -> FleetFile:
    """Every message and metadata record of a finished fleet.mcap, or BadRecording."""
    p = recording_path(path)
    try:
        fh = open_regular(p, RECORDING_CAP, "recording")  # never a FIFO, a device, or > 8 GiB
    except InputFileError as e:
        raise BadRecording(str(e)) from None
    with fh:
        try:
            reader = make_reader(fh)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            msgs = [Recorded(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _s, ch, m in reader.iter_messages(log_time_order=True)]
        except Exception as e:  # noqa: BLE001 - any parse failure is a broken file
            raise BadRecording(f"{short(str(p))}: an unreadable MCAP file ({type(e).__name__}: "
                               f"{short(str(e), 200)}); {EXPECTED}") from None
    return FleetFile(meta, msgs)
