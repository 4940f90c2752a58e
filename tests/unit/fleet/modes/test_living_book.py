"""The supervisor's book keeps a bounded number of rows in memory and the rest on disk."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.modes.living.report import Book, Rows
from protocol import live as lv


def test_rows_spill_beyond_the_limit_and_read_back_in_order(tmp_path: Path) -> None:
    rows = Rows(tmp_path / "r.jsonl", limit=3)
    for k in range(8):
        rows.append({"k": k})
    on_disk = (tmp_path / "r.jsonl").read_text().splitlines()
    assert [json.loads(x)["k"] for x in on_disk] == [0, 1, 2, 3, 4, 5]  # two spills of 3
    assert len(rows._held) == 2  # only what is not on disk yet is held
    assert [r["k"] for r in rows] == list(range(8)) and len(rows) == 8
    assert rows.first() == {"k": 0} and rows.last() == {"k": 7}


def test_a_torn_row_on_disk_is_a_clear_error(tmp_path: Path) -> None:
    rows = Rows(tmp_path / "r.jsonl", limit=1)
    rows.append({"k": 0})
    with open(tmp_path / "r.jsonl", "a") as fh:
        fh.write('{"k": 1')
    with pytest.raises(ValueError, match=r"r\.jsonl:2: not a recorded row"):
        list(rows)


def _status(t: int, robot: str, peer: str) -> lv.StatusReport:
    enc = [lv.EncounterRecord(peer=peer, start_t=t - 1, end_t=t, start_s=(t - 1) * 5.0,
                              end_s=t * 5.0, outcome="out of range")] if t % 2 else []
    ex = [lv.ExchangeRecord(teacher=peer, asked_t=t, arrived_s=t * 5.0, ended_t=t,
                            outcome="learned", strategy="boundary", n_used=10,
                            p_enc_used="0.5", pseudo_samples=20, bytes=1000 + t,
                            messages=2)] if t % 3 == 0 else []
    return lv.StatusReport(t=t, accuracy=0.1 + t / 100, macro_accuracy=0.1, classes=[1, 2],
                           num_classes=4, kt_bytes=100 * t, sent_bytes=50 * t,
                           encounters=enc, exchanges=ex, next_cell=f"{t}_0")


def test_a_spilled_book_reports_what_an_unspilled_one_does(tmp_path: Path) -> None:
    kept, spilled = Book(5.0), Book(5.0, tmp_path, limit=2)  # spill every other row
    for t in range(12):
        statuses = {"r00": _status(t, "r00", "r01"), "r01": _status(t, "r01", "r00")}
        for book in (kept, spilled):
            book.tick(t, t * 5.0, statuses, ["r00", "r01"])
    assert (tmp_path / "supervisor.book.timeline.jsonl").stat().st_size > 0
    assert spilled.section() == kept.section()
    # the progress count: each encounter once, though both robots reported it
    assert spilled.ended == kept.ended == len(kept.section()["encounters"]) == 6
