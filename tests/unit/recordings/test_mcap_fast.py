"""McapLog's fast paths (batched messages, the cheaper chunk finish) write exactly the bytes
of mcap's own Writer, untouched, called once per message; and never hold more than a chunk in
memory."""

from __future__ import annotations

import random

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from recordings.mcap_fast import fast_add_messages
from recordings.mcap_io import (
    MESSAGE_ENCODING,
    PROFILE,
    ROBOT_CHUNK_BYTES,
    McapLog,
    read_messages,
)


def _write(path, messages, *, chunk_size: int) -> None:
    log = McapLog(path, chunk_size=chunk_size)
    log.metadata("robot", {"id": "r1", "run": "x"})
    for topic, data, log_time, publish_time, seq in messages:
        log.write(topic, data, log_time=log_time, publish_time=publish_time, seq=seq)
    log.close()


def _write_with_library(path, messages, *, chunk_size: int) -> None:
    """The same file through mcap's public Writer API alone, no fast path installed."""
    with open(path, "wb") as fh:
        writer = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=PROFILE)
        writer.add_metadata("robot", {"id": "r1", "run": "x"})
        channels: dict[str, int] = {}
        for topic, data, log_time, publish_time, seq in messages:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, 0)
            writer.add_message(channels[topic], log_time, data, publish_time, seq)
        writer.finish()


def test_fast_path_is_in_use():
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        log = McapLog(f"{tmp}/a.mcap")
        assert log._add_all != log._add_one_by_one and log._fill is not None
        assert "_Writer__finalize_chunk" in vars(log._writer)  # the cheaper chunk finish
        log.close()


def test_fast_path_writes_the_same_file_byte_for_byte(tmp_path):
    rng = random.Random(7)
    topics = [f"fleet/run/r{i}/cpm" for i in range(5)]
    messages = []
    t = 1_000_000
    for seq in range(3000):
        t += rng.randint(-50, 500)  # log times not always increasing, as across threads
        size = rng.choice([0, 1, 40, 1000, 5000, 70_000])  # some larger than a chunk
        messages.append((rng.choice(topics), rng.randbytes(size), t, t - rng.randint(0, 99),
                         seq))
    for chunk_size in (4096, 32 * 1024, ROBOT_CHUNK_BYTES):
        a, b = tmp_path / f"fast{chunk_size}.mcap", tmp_path / f"lib{chunk_size}.mcap"
        _write(a, messages, chunk_size=chunk_size)
        _write_with_library(b, messages, chunk_size=chunk_size)
        assert a.read_bytes() == b.read_bytes()
        msgs, meta, complete = read_messages(a)
        assert complete and meta["robot"]["id"] == "r1"
        assert [(m.topic, m.data, m.log_time, m.publish_time, m.sequence) for m in msgs] == \
            messages
        with open(a, "rb") as fh:
            summary = make_reader(fh).get_summary()
            assert summary.statistics.message_count == len(messages)


def test_never_more_than_one_chunk_in_memory(tmp_path):
    rng = random.Random(3)
    log = McapLog(tmp_path / "b.mcap", chunk_size=4096)
    on_disk = 0
    for seq in range(500):
        data = rng.randbytes(rng.choice([10, 300, 1000, 5000]))
        log.write("fleet/run/a/cpm", data, log_time=seq, publish_time=seq, seq=seq)
        assert log._fill() + log._batch_bytes <= 4096 + 31 + len(data)
        size = (tmp_path / "b.mcap").stat().st_size
        assert size >= on_disk
        on_disk = size
    log.close()


def test_one_call_for_many_chunks_matches_add_message(tmp_path):
    """fast_add_messages given more rows than a chunk holds finishes each chunk where
    add_message would, mid-list, and goes on in the next."""
    rng = random.Random(11)
    rows = [(0, 1000 + 7 * i - rng.randint(0, 20), rng.randbytes(rng.choice([3, 500, 9000])),
             i, i) for i in range(400)]
    files = []
    for fast in (True, False):
        path = tmp_path / f"{fast}.mcap"
        with open(path, "wb") as fh:
            writer = Writer(fh, chunk_size=4096, compression=CompressionType.ZSTD)
            writer.start(profile=PROFILE)
            writer.register_channel("fleet/run/a/cpm", MESSAGE_ENCODING, 0)
            if fast:
                add_all = fast_add_messages(writer)
                assert add_all is not None
                add_all(rows[:150])
                add_all(rows[150:])
            else:
                for row in rows:
                    writer.add_message(*row)
            writer.finish()
        files.append(path.read_bytes())
    assert files[0] == files[1]
    with open(tmp_path / "True.mcap", "rb") as fh:
        assert make_reader(fh).get_summary().statistics.chunk_count > 50
