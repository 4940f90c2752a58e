"""McapLog's batched fast message path writes exactly the bytes of mcap's own
Writer.add_message called once per message, and never holds more than a chunk in memory."""

from __future__ import annotations

import random

from mcap.reader import make_reader

from recordings.mcap_io import McapLog, read_messages


def _write(path, messages, *, fast: bool, chunk_size: int) -> None:
    log = McapLog(path, chunk_size=chunk_size)
    if not fast:
        log._add = log._writer.add_message  # the library's public path, one message at a time
        log._fill = None
    log.metadata("robot", {"id": "r1", "run": "x"})
    for topic, data, log_time, publish_time, seq in messages:
        log.write(topic, data, log_time=log_time, publish_time=publish_time, seq=seq)
    log.close()


def test_fast_path_is_in_use():
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        log = McapLog(f"{tmp}/a.mcap")
        assert log._add != log._writer.add_message and log._fill is not None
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
    for chunk_size in (4096, 32 * 1024):
        a, b = tmp_path / f"fast{chunk_size}.mcap", tmp_path / f"lib{chunk_size}.mcap"
        _write(a, messages, fast=True, chunk_size=chunk_size)
        _write(b, messages, fast=False, chunk_size=chunk_size)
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
