"""Fast paths over mcap's Writer: adding a message and finishing a chunk, same bytes."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from itertools import chain

import zstandard
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

# A Message record: opcode, record length, channel id, sequence, log time, publish time, data.
MESSAGE_RECORD_HEAD = struct.Struct("<BQHIQQ")

Row = tuple[int, int, bytes, int, int]  # channel id, log time, data, publish time, sequence
AddMessages = Callable[[list[Row]], None]


def chunk_fill(writer: Writer) -> Callable[[], int] | None:
    """Bytes in the writer's open chunk (what a SIGKILL would lose), or None if unknown."""
    chunk = getattr(writer, "_Writer__chunk_builder", None)
    if chunk is None or not hasattr(getattr(chunk, "record_writer", None), "count"):
        return None
    return lambda: chunk.record_writer.count


def fast_add_messages(writer: Writer) -> AddMessages | None:
    """`writer.add_message` for each row in turn, for a chunked writer, in one Python loop.

    mcap's add_message builds a Message object and writes it field by field through a
    seeking record builder: about 20 us a message here, on the robots' round trip. This does
    the same bookkeeping on the same Writer state (statistics, the chunk's message index,
    the chunk's records, finishing a chunk once it holds more than chunk_size bytes) with one
    struct pack per message and one buffer write per chunk, so the file is byte for byte what
    add_message writes (tests/unit/recordings/test_mcap_fast.py checks it). It relies on the
    Writer's private attributes of mcap 1.x: where they are missing it returns None and the
    caller uses the public add_message.
    """
    try:
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        chunk_size = writer._Writer__chunk_size  # type: ignore[attr-defined]
        writer._Writer__finalize_chunk  # type: ignore[attr-defined]  # noqa: B018
        chunk.record_writer._buffer  # noqa: B018 - present in every mcap 1.x
        stats.channel_message_counts  # noqa: B018
    except AttributeError:
        return None
    if chunk is None:
        return None
    pack = MESSAGE_RECORD_HEAD.pack
    head = MESSAGE_RECORD_HEAD.size
    opcode = int(Opcode.MESSAGE)
    counts = stats.channel_message_counts

    def add_all(rows: list[Row]) -> None:
        i, n = 0, len(rows)
        while i < n:
            buf = chunk.record_writer._buffer  # replaced by a new one after every chunk
            pos = buf.tell()
            indices = chunk.message_indices
            s_first, s_start, s_end = stats.message_count == 0, stats.message_start_time, \
                stats.message_end_time
            c_first, c_start, c_end = chunk.num_messages == 0, chunk.message_start_time, \
                chunk.message_end_time
            parts: list[bytes] = []
            first = i
            while i < n:
                channel_id, log_time, data, publish_time, sequence = rows[i]
                i += 1
                # Writer.add_message: file statistics; ChunkBuilder.add_message: chunk times.
                if s_first or log_time < s_start:
                    s_start, s_first = log_time, False
                if log_time > s_end:
                    s_end = log_time
                if c_first or log_time < c_start:
                    c_start, c_first = log_time, False
                if log_time > c_end:
                    c_end = log_time
                counts[channel_id] += 1
                index = indices.get(channel_id)
                if index is None:
                    index = indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                               records=[])
                index.records.append((log_time, pos))
                parts.append(pack(opcode, head - 9 + len(data), channel_id, sequence, log_time,
                                  publish_time))
                parts.append(data)
                pos += head + len(data)
                if pos > chunk_size:
                    break
            buf.write(b"".join(parts))
            stats.message_start_time, stats.message_end_time = s_start, s_end
            stats.message_count += i - first
            chunk.message_start_time, chunk.message_end_time = c_start, c_end
            chunk.num_messages += i - first
            if pos > chunk_size:
                writer._Writer__finalize_chunk()  # type: ignore[attr-defined]

    return add_all


# A Chunk record up to its compressed data: opcode, record length, start and end time,
# uncompressed size and CRC, the compression name (length-prefixed) and the data's length.
_CHUNK_HEAD = struct.Struct("<BQQQQII4sQ")
_ZSTD = b"zstd"


def fast_finish_chunk(writer: Writer) -> Callable[[], None] | None:
    """Replace the writer's chunk finish with one that writes the same bytes, cheaper.

    mcap's finish writes each message index entry with two struct calls through a seeking
    record builder and makes a new zstd compressor per chunk (zstandard.compress): about
    110 us hot for a 32 KB chunk, on the round trip of the message that fills it. This
    packs each channel's index in one call and keeps one compressor for the writer
    (`zstandard.compress` is documented as `ZstdCompressor(level=3).compress`, so the frame
    is the same). Installed on the instance, it is what add_message, flush and finish call.
    Returns None, leaving the writer as it was, where the private attributes of mcap 1.x are
    missing or the writer is not a chunked zstd one with CRCs on (then its own finish runs).
    """
    try:
        builder = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        stats = writer._Writer__statistics  # type: ignore[attr-defined]
        records = writer._Writer__record_builder  # type: ignore[attr-defined]
        stream = writer._Writer__stream  # type: ignore[attr-defined]
        indices = writer._Writer__chunk_indices  # type: ignore[attr-defined]
        flush = writer._Writer__flush  # type: ignore[attr-defined]
        compression = writer._Writer__compression  # type: ignore[attr-defined]
        crcs = writer._Writer__enable_crcs  # type: ignore[attr-defined]
        index_types = writer._Writer__index_types  # type: ignore[attr-defined]
        writer._Writer__finalize_chunk  # type: ignore[attr-defined]  # noqa: B018
    except AttributeError:
        return None
    if builder is None or compression != CompressionType.ZSTD or not crcs:
        return None
    compress = zstandard.ZstdCompressor(level=3).compress
    with_index = bool(index_types & IndexType.MESSAGE)
    chunk_op, index_op = int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX)

    def finish() -> None:
        if builder.num_messages == 0:
            return
        stats.chunk_count += 1
        data = builder.end()
        packed = compress(data)
        start_time, end_time = builder.message_start_time, builder.message_end_time
        flush()
        chunk_start = stream.tell()
        head_fields = _CHUNK_HEAD.size - 9
        records.write(_CHUNK_HEAD.pack(chunk_op, head_fields + len(packed), start_time,
                                       end_time, len(data), zlib.crc32(data), len(_ZSTD),
                                       _ZSTD, len(packed)))
        records.write(packed)
        chunk_length = records.count
        index_start = chunk_start + chunk_length  # chunk and index reach the file in one write
        offsets: dict[int, int] = {}
        length = 0
        if with_index:
            parts = []
            for channel_id, index in builder.message_indices.items():
                offsets[channel_id] = index_start + length
                n = len(index.records)
                # MessageIndex: opcode, length, channel id, byte length of the entries, then
                # (log time, offset) per message, as MessageIndex.write writes them.
                part = struct.pack(f"<BQHI{2 * n}Q", index_op, 6 + 16 * n, channel_id,
                                   16 * n, *chain.from_iterable(index.records))
                parts.append(part)
                length += len(part)
            records.write(b"".join(parts))
        flush()
        indices.append(ChunkIndex(
            message_start_time=start_time, message_end_time=end_time,
            chunk_start_offset=chunk_start, chunk_length=chunk_length,
            message_index_offsets=offsets, message_index_length=length,
            compression="zstd", compressed_size=len(packed), uncompressed_size=len(data)))
        builder.reset()

    writer._Writer__finalize_chunk = finish  # type: ignore[attr-defined]
    return finish
