"""Open a finished fleet.mcap for a reader (view, export): one clear error for bad input."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import msgpack
from mcap.reader import make_reader

from recordings.files import RECORDING_CAP, InputFileError, open_regular
from recordings.mcap_io import Recorded

MCAP_MAGIC = b"\x89MCAP0\r\n"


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


def open_recording(path: str | Path) -> FleetFile:
    """Every message and metadata record of a finished fleet.mcap, or BadRecording."""
    p = Path(path)
    try:
        fh = open_regular(p, RECORDING_CAP, "recording")  # never a FIFO, a device, or > 1 GiB
    except InputFileError as e:
        raise BadRecording(str(e)) from None
    with fh:
        head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise BadRecording(f"{p}: not an MCAP file")
        fh.seek(-len(MCAP_MAGIC), 2)
        if fh.read() != MCAP_MAGIC:
            raise BadRecording(f"{p}: truncated MCAP file (no footer; `fleet` reads only "
                               "finished recordings)")
        fh.seek(0)
        try:
            reader = make_reader(fh)
            meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            msgs = [Recorded(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _s, ch, m in reader.iter_messages(log_time_order=True)]
        except Exception as e:  # noqa: BLE001 - any parse failure is a broken file
            raise BadRecording(f"{p}: unreadable MCAP file ({type(e).__name__}: {e})") from None
    if "run_id" not in meta.get("fleet", {}):
        raise BadRecording(f"{p}: not a fleet recording (no 'fleet' metadata record)")
    return FleetFile(meta, msgs)
