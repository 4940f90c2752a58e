"""MCAP files of bus traffic: chunked zstd writer per process, crash-tolerant reader, merger."""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from recordings.files import RECORDING_CAP, InputFileError, open_regular, read_capped, short
from recordings.mcap_fast import (
    MESSAGE_RECORD_HEAD,
    chunk_fill,
    fast_add_messages,
    fast_finish_chunk,
)

MESSAGE_ENCODING = "msgpack"
PROFILE = "ccl-fleet"
# A robot killed mid-run loses at most its open chunk (about 125 messages of 1 KB). A chunk
# costs a fixed part (zstd call, CRC, index, file write) plus a part per message, and lands on
# the round trip that fills it: against 32 KB, 128 KB chunks cost 40 % less CPU a message and
# fall on a quarter as many round trips, which took the round trip's p90 ratio from
# 1.23-1.36 to 1.17-1.27 with no worse p99 (docs/benchmarks.md, "Where the p90 goes").
ROBOT_CHUNK_BYTES = 128 * 1024
FLEET_CHUNK_BYTES = 1024 * 1024


class RecordingError(InputFileError):
    """A recording that cannot be read (not MCAP, truncated, garbage); one-line message."""


EXCHANGES = "exchanges"  # metadata record of a process: what answered each of its requests


def exchanges_record(exchanges: list[tuple[int, tuple[str, int] | None]]) -> dict[str, str]:
    """The `exchanges` metadata record: [request seq, replier, reply seq] per request sent, in
    order (replier and reply seq null when no reply came; a duplicated request appears twice)."""
    rows = [[q, *(r if r is not None else (None, None))] for q, r in exchanges]
    return {"requests": json.dumps(rows)}


INPUTS = "inputs"  # metadata record of a process: the messages it handled, in order


def inputs_record(inputs: list[tuple[str, int]]) -> dict[str, str]:
    """The `inputs` metadata record: [sender, seq] of every message handled, in order."""
    return {"handled": json.dumps([list(i) for i in inputs])}


# A process spills its `inputs` and `exchanges` to its log in parts of this many rows as it
# goes (metadata records `inputs#0`, `inputs#1`, ..., then the rest as `inputs` when it
# closes), so a robot that runs for days holds a bounded book; the merge joins them again.
SPILL_ROWS = 4096
_ROWS_KEY = {EXCHANGES: "requests", INPUTS: "handled"}


def part_name(name: str, k: int) -> str:
    """The metadata name of the k-th spilled part of record `name`."""
    return f"{name}#{k}"


def joined(meta: dict[str, dict[str, str]], name: str) -> dict[str, str] | None:
    """Record `name` of one process's log with its spilled parts before it, in order (None:
    the log has neither); ValueError if a part is not a record of that kind."""
    key = _ROWS_KEY[name]
    parts = sorted((int(n.split("#", 1)[1]), n) for n in meta
                   if n.startswith(name + "#") and n.split("#", 1)[1].isdigit())
    names = [n for _, n in parts] + ([name] if name in meta else [])
    if not names:
        return None
    rows: list[object] = []
    for n in names:
        try:
            rows.extend(json.loads(meta[n][key]))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"not an {name} record ({n}): {e}") from None
    return {key: json.dumps(rows)}


def parse_inputs(record: dict[str, str]) -> list[tuple[str, int]]:
    """Inverse of `inputs_record` (ValueError if it is not one)."""
    try:
        return [(str(src), int(seq)) for src, seq in json.loads(record["handled"])]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not an inputs record: {e}") from None


def parse_exchanges(record: dict[str, str]) -> dict[int, list[tuple[str, int] | None]]:
    """Inverse of `exchanges_record`: request seq -> what answered it, per time it was sent."""
    out: dict[int, list[tuple[str, int] | None]] = {}
    try:
        for q, src, seq in json.loads(record["requests"]):
            out.setdefault(int(q), []).append(None if src is None else (str(src), int(seq)))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"not an exchanges record: {e}") from None
    return out


@dataclass(frozen=True)
class Recorded:
    """One message as it crossed the bus."""

    topic: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


class _FlushingFile:
    """A binary file that hands every write to the OS immediately."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed in close()

    def write(self, data: bytes) -> int:
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


class McapLog:
    """Appends messages to an MCAP file, one channel per key expression.

    Messages are batched: `write` only appends to a list until the batch would complete the
    open chunk, and then the whole batch goes through the writer at once, which finishes the
    chunk and hands it to the OS. So the messages held in memory (the batch plus the open
    chunk) never exceed one chunk, the same bound as writing each message at once, and the
    file is byte for byte the same (tests/unit/recordings/test_mcap_fast.py); the per-message
    Python cost leaves the robots' round trips, except the one in a chunk's worth that writes
    the batch.
    """

    def __init__(self, path: str | Path, *, chunk_size: int = ROBOT_CHUNK_BYTES) -> None:
        self.path = Path(path)
        # Flushed after every write: each finished chunk reaches the file at once, so a
        # process killed with SIGKILL loses at most the chunk still being filled in memory.
        self._fh = _FlushingFile(self.path)
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE)
        fast_finish_chunk(self._writer)  # or the writer keeps its own chunk finish
        self._add_all = fast_add_messages(self._writer) or self._add_one_by_one
        self._fill = chunk_fill(self._writer)  # None: write every message at once
        self._chunk_size = chunk_size
        self._batch: list[tuple[int, int, bytes, int, int]] = []
        self._batch_bytes = 0
        self._open = self._fill() if self._fill is not None else 0  # bytes in the open chunk
        self._channels: dict[str, int] = {}
        self._closed = False

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def write(self, topic: str, data: bytes, *, log_time: int, publish_time: int, seq: int) -> None:
        cid = self._channels.get(topic)
        if cid is None:
            self._write_batch()  # the channel record follows the messages logged before it
            cid = self._writer.register_channel(topic, MESSAGE_ENCODING, 0)
            self._channels[topic] = cid
            if self._fill is not None:
                self._open = self._fill()
        if self._fill is None:
            self._add_all([(cid, log_time, data, publish_time, seq)])
            return
        self._batch.append((cid, log_time, data, publish_time, seq))
        self._batch_bytes += MESSAGE_RECORD_HEAD.size + len(data)
        # The writer finishes a chunk once it holds more than chunk_size bytes: write the
        # batch exactly when it would, so chunks and file match writing one by one.
        if self._open + self._batch_bytes > self._chunk_size:
            self._write_batch()

    def _write_batch(self) -> None:
        batch, self._batch, self._batch_bytes = self._batch, [], 0
        if batch:
            self._add_all(batch)
        if self._fill is not None:
            self._open = self._fill()  # only the writer changes the open chunk

    def _add_one_by_one(self, rows: list[tuple[int, int, bytes, int, int]]) -> None:
        for cid, log_time, data, publish_time, seq in rows:
            self._writer.add_message(cid, log_time, data, publish_time, seq)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._write_batch()
            self._writer.finish()
        finally:
            self._fh.close()


def read_messages(path: str | Path) -> tuple[list[Recorded], dict[str, dict[str, str]], bool]:
    """All messages and metadata of a file; the bool says whether the file was complete.

    An unfinished file (its writer was killed) fails `make_reader`, but a NonSeekingReader
    still returns every complete chunk, so a crashed robot's log is readable up to its last
    flushed chunk.
    """
    raw = read_capped(path, RECORDING_CAP, "recording")
    try:
        reader = make_reader(io.BytesIO(raw))
        reader.get_summary()
        complete = raw.endswith(b"\x89MCAP0\r\n") and len(raw) > 16
    except Exception:  # noqa: BLE001 - any parse failure (McapError or worse) = "incomplete"
        complete = False
    msgs: list[Recorded] = []
    meta: dict[str, dict[str, str]] = {}
    reader = NonSeekingReader(io.BytesIO(raw))
    try:
        for _schema, channel, m in reader.iter_messages(log_time_order=False):
            msgs.append(Recorded(channel.topic, m.log_time, m.publish_time, m.sequence, m.data))
    except Exception:  # noqa: BLE001 - a truncated tail ends the readable part
        complete = False
    try:
        for md in NonSeekingReader(io.BytesIO(raw)).iter_metadata():
            meta[md.name] = dict(md.metadata)
    except Exception:  # noqa: BLE001
        complete = False
    return msgs, meta, complete


def iter_fleet(path: str | Path) -> Iterator[Recorded]:
    """Messages of a finished fleet.mcap in log-time order (official reader, seeking).

    Anything the reader trips on (McapError, a truncated or garbage file, a bad chunk) is a
    RecordingError naming the file, never a reader traceback.
    """
    with open_regular(path, RECORDING_CAP, "recording") as fh:
        try:
            reader = make_reader(fh)
            for _schema, channel, m in reader.iter_messages(log_time_order=True):
                yield Recorded(channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
        except (OSError, MemoryError):
            raise
        except Exception as e:  # noqa: BLE001 - the mcap reader raises many kinds of error
            raise RecordingError(f"{short(str(path))}: not a complete MCAP recording "
                                 f"({type(e).__name__}: {short(str(e), 200)}); a run folder "
                                 "whose supervisor was killed is assembled by `fleet merge "
                                 "RUN`") from None


def merge(parts: list[Path], out: Path, metadata: dict[str, dict[str, str]]) -> dict[str, object]:
    """Merge per-robot logs into one file, every message once, ordered by log time.

    The file is written beside `out` and renamed over it only once complete and synced, so a
    full disk (or a crash) never leaves a truncated `out` nor destroys the previous one; the
    OSError is raised after the partial file is removed.
    """
    everything: list[tuple[int, str, int, Recorded]] = []
    incomplete: list[str] = []
    unreadable: dict[str, str] = {}
    for p in parts:
        try:
            msgs, meta, complete = read_messages(p)
        except InputFileError as e:  # a part that is not a file we wrote: a gap, named
            unreadable[p.stem] = str(e)
            continue
        if not complete:
            incomplete.append(p.stem)
        robot = meta.get("robot", {}).get("id", p.stem)
        everything.extend((m.log_time, robot, m.sequence, m) for m in msgs)
        for name in (EXCHANGES, INPUTS):
            try:
                rec = joined(meta, name)
            except ValueError as e:
                unreadable[p.stem] = str(e)
                continue
            if rec is not None:
                metadata = {**metadata, f"{name}/{robot}": rec}
    everything.sort(key=lambda r: r[:3])
    gaps = {robot: "log ended early (process killed); complete chunks kept, messages of its "
            "last chunk lost" for robot in incomplete}
    gaps.update({robot: f"log unreadable: {why}" for robot, why in unreadable.items()})
    tmp = out.with_name(out.name + ".partial")
    try:
        log = McapLog(tmp, chunk_size=FLEET_CHUNK_BYTES)
        try:
            for name, data in metadata.items():
                log.metadata(name, data)
            if gaps:  # the merged log says where it has holes
                log.metadata("gaps", gaps)
            for _, _, _, m in everything:
                log.write(m.topic, m.data, log_time=m.log_time, publish_time=m.publish_time,
                          seq=m.sequence)
        finally:
            log.close()
        replace_durably(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {
        "messages": len(everything),
        "bytes": sum(len(r[3].data) for r in everything),
        "incomplete_parts": incomplete + sorted(unreadable),
    }


def replace_durably(tmp: Path, out: Path) -> None:
    """fsync `tmp` (a full disk may only show here), rename it over `out`, fsync the folder."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, out)
    dfd = os.open(out.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
