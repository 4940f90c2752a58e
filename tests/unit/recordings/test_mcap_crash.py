"""A process killed with SIGKILL mid-log leaves an MCAP whose complete chunks are readable."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from mcap.reader import make_reader

from recordings.mcap_io import merge, read_messages

WRITER = textwrap.dedent("""
    import os, signal, sys
    from recordings.mcap_io import McapLog
    log = McapLog(sys.argv[1], chunk_size=4096)
    log.metadata("robot", {"id": "victim"})
    for i in range(int(sys.argv[2])):
        log.write("fleet/r/victim/cpm", bytes([i % 256]) * 500, log_time=i, publish_time=i,
                  seq=i)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_sigkill_leaves_complete_chunks_readable_and_merge_records_the_gap(tmp_path):
    part = tmp_path / "victim.mcap"
    proc = subprocess.run([sys.executable, "-c", WRITER, str(part), "100"])
    assert proc.returncode == -9
    msgs, meta, complete = read_messages(part)
    assert not complete
    # 100 messages of 500 B in 4 KiB chunks: all but the last unfinished chunk survive.
    assert 80 <= len(msgs) < 100
    assert [m.sequence for m in msgs] == list(range(len(msgs)))
    assert meta["robot"]["id"] == "victim"
    out = tmp_path / "fleet.mcap"
    info = merge([part], out, {"fleet": {"run_id": "r"}})
    assert info["incomplete_parts"] == ["victim"] and info["messages"] == len(msgs)
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "victim" in meta["gaps"]
        assert sum(1 for _ in reader.iter_messages()) == len(msgs)


def test_finished_log_is_complete(tmp_path):
    from recordings.mcap_io import McapLog

    log = McapLog(tmp_path / "ok.mcap")
    log.write("fleet/r/a/cpm", b"x", log_time=1, publish_time=1, seq=0)
    log.close()
    msgs, _, complete = read_messages(tmp_path / "ok.mcap")
    assert complete and len(msgs) == 1
