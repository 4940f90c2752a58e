"""A robot's book of what it handled goes to its log in parts as the run goes (a fleet that
runs for days holds a bounded book, issue 30), and the merge joins the parts in order."""

from __future__ import annotations

from recordings.ledger import Ledger
from recordings.mcap_io import (
    INPUTS,
    SPILL_ROWS,
    merge,
    parse_exchanges,
    parse_inputs,
    read_messages,
)


def test_inputs_and_exchanges_spill_in_parts_and_merge_whole(tmp_path):
    led = Ledger("r00", "run", tmp_path)
    n = 2 * SPILL_ROWS + 17
    for i in range(n):
        led.on_input("r01", i)
        led.on_exchange(("r00", i), ("r01", i) if i % 3 else None)
    assert len(led.inputs) == 17 and len(led.exchanges) == 17  # the rest is on disk
    led.close()
    _, meta, complete = read_messages(tmp_path / "r00.mcap")
    assert complete and {f"{INPUTS}#0", f"{INPUTS}#1", INPUTS} <= meta.keys()
    merge([tmp_path / "r00.mcap"], tmp_path / "fleet.mcap", {})
    _, fleet, _ = read_messages(tmp_path / "fleet.mcap")
    assert parse_inputs(fleet["inputs/r00"]) == [("r01", i) for i in range(n)]
    ex = parse_exchanges(fleet["exchanges/r00"])
    assert len(ex) == n and ex[3] == [None] and ex[4] == [("r01", 4)]
    assert not any("#" in name for name in fleet)  # the merged file has one record each


def test_without_a_log_the_book_stays_in_memory():
    led = Ledger("r00", "run", None)
    for i in range(SPILL_ROWS + 1):
        led.on_input("r01", i)
    assert len(led.inputs) == SPILL_ROWS + 1
