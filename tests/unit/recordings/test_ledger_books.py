"""The ledger's books to the byte: sent, received, rejected, lost, by stage, kind and link."""

from __future__ import annotations

import json
from pathlib import Path

from fleet.run.results import _ledger_totals
from protocol import envelope
from protocol.messages import Ack, ClassesQuery, ClassesReply, Shutdown, stage_report
from recordings.ledger import Ledger
from recordings.mcap_io import merge, read_messages
from recordings.report import report

RUN = "books"

# (sender, receiver, kind, stage, bytes): known payloads, every size distinct so that a byte
# counted in the wrong book cannot cancel out.
STUDENT_SENDS = [("teacher1", "classes.query", 1, 41), ("teacher1", "program.query", 1, 302),
                 ("teacher2", "program.query", 2, 307), ("supervisor", "control.stage_report",
                                                         1, 523),
                 ("supervisor", "control.stage_report", 2, 529), ("supervisor", "ack", 3, 17)]
TEACHER_SENDS = [("student0", "classes.reply", 1, 113), ("student0", "program.pseudo", 1, 2011),
                 ("supervisor", "ack", 3, 19)]  # a kind and a stage the student's books have too


def _student(out: Path | None) -> Ledger:
    led = Ledger("student0", RUN, out)
    for seq, (dst, kind, stage, n) in enumerate(STUDENT_SENDS):
        led.on_send(f"fleet/{RUN}/{dst}/x", bytes(n), kind=kind, dst=dst, seq=seq, stage=stage,
                    t=1000 + seq, log_time=2000 + seq)
    for n, stage in ((113, 1), (2011, 1), (97, 2), (5, 3)):
        led.on_receive(bytes(n), stage=stage)
    led.on_receive(bytes(77), stage=None)  # undecodable: rejected, not received
    led.on_rejected(bytes(33), "forbidden")
    led.on_rejected(bytes(34), "forbidden")
    led.on_lost(bytes(307))  # the stage-2 program query never arrived
    led.on_outside(bytes(11), bytes(13))
    led.on_outside(bytes(19), None)  # a publication from outside: no reply
    return led


def _teacher(out: Path | None) -> Ledger:
    led = Ledger("teacher1", RUN, out)
    for seq, (dst, kind, stage, n) in enumerate(TEACHER_SENDS):
        led.on_send(f"fleet/{RUN}/{dst}/x", bytes(n), kind=kind, dst=dst, seq=seq, stage=stage,
                    t=seq)
    led.on_receive(bytes(41), stage=1)
    led.on_receive(bytes(302), stage=1)
    return led


STUDENT_BOOKS = {
    "robot": "student0", "run": RUN,
    "sent": {"messages": 6, "bytes": 41 + 302 + 307 + 523 + 529 + 17},
    "received": {"messages": 4, "bytes": 113 + 2011 + 97 + 5},
    "rejected": {"messages": 3, "bytes": 77 + 33 + 34},
    "rejected_why": {"forbidden": {"messages": 2, "bytes": 67},
                     "undecodable": {"messages": 1, "bytes": 77}},
    "lost": {"messages": 1, "bytes": 307},
    "outside": {"received": {"messages": 2, "bytes": 30}, "sent": {"messages": 1, "bytes": 13}},
    "by_stage": {
        "1": {"sent_messages": 3, "sent_bytes": 41 + 302 + 523, "received_messages": 2,
              "received_bytes": 113 + 2011},
        "2": {"sent_messages": 2, "sent_bytes": 307 + 529, "received_messages": 1,
              "received_bytes": 97},
        "3": {"sent_messages": 1, "sent_bytes": 17, "received_messages": 1,
              "received_bytes": 5},
    },
    "by_kind": {"ack": {"messages": 1, "bytes": 17},
                "classes.query": {"messages": 1, "bytes": 41},
                "control.stage_report": {"messages": 2, "bytes": 523 + 529},
                "program.query": {"messages": 2, "bytes": 302 + 307}},
    "links": {"student0->supervisor": {"messages": 3, "bytes": 523 + 529 + 17},
              "student0->teacher1": {"messages": 2, "bytes": 41 + 302},
              "student0->teacher2": {"messages": 1, "bytes": 307}},
}


def test_every_book_of_one_robot() -> None:
    led = _student(None)
    assert led.summary() == STUDENT_BOOKS
    # Books are mutually consistent: stages and kinds and links each add up to the totals.
    s = led.summary()
    for book in ("by_kind", "links"):
        assert sum(v["bytes"] for v in s[book].values()) == s["sent"]["bytes"]
        assert sum(v["messages"] for v in s[book].values()) == s["sent"]["messages"]
    assert sum(v["sent_bytes"] for v in s["by_stage"].values()) == s["sent"]["bytes"]
    assert sum(v["received_bytes"] for v in s["by_stage"].values()) == s["received"]["bytes"]


def test_the_books_a_robot_writes_and_the_sends_it_logs(tmp_path: Path) -> None:
    led = _student(tmp_path)
    led.close()
    assert json.loads((tmp_path / "student0.ledger.json").read_text()) == STUDENT_BOOKS
    msgs, meta, complete = read_messages(tmp_path / "student0.mcap")
    assert complete and meta["robot"]["id"] == "student0"
    assert [(m.topic, m.sequence, m.publish_time, m.log_time, len(m.data)) for m in msgs] == [
        (f"fleet/{RUN}/{dst}/x", seq, 1000 + seq, 2000 + seq, n)
        for seq, (dst, _, _, n) in enumerate(STUDENT_SENDS)]  # sends only, each once


def test_fleet_totals_per_robot_stage_kind_and_link() -> None:
    ledgers = {"student0": _student(None).summary(), "teacher1": _teacher(None).summary()}
    ledgers = json.loads(json.dumps(ledgers))  # as read back from robots/<id>.ledger.json
    sent_s, sent_t = sum(n for *_, n in STUDENT_SENDS), 113 + 2011 + 19
    assert _ledger_totals(ledgers) == {
        "total_bytes": sent_s + sent_t,
        "total_messages": 9,
        "received_bytes": (113 + 2011 + 97 + 5) + (41 + 302),
        "received_messages": 6,
        "lost_bytes": 307,
        "lost_messages": 1,
        "outside": {"received": {"bytes": 30, "messages": 2}, "sent": {"bytes": 13, "messages": 1}},
        "rejected": {"forbidden": {"bytes": 67, "messages": 2},
                     "undecodable": {"bytes": 77, "messages": 1}},
        "by_robot": {
            "student0": {"sent_bytes": sent_s, "sent_messages": 6,
                         "received_bytes": 2226, "received_messages": 4,
                         "rejected_messages": 3},
            "teacher1": {"sent_bytes": sent_t, "sent_messages": 3, "received_bytes": 343,
                         "received_messages": 2, "rejected_messages": 0},
        },
        "by_stage": {"1": {"bytes": 41 + 302 + 523 + 113 + 2011, "messages": 5},  # sends only
                     "2": {"bytes": 307 + 529, "messages": 2},
                     "3": {"bytes": 17 + 19, "messages": 2}},
        "by_kind": {"ack": {"bytes": 17 + 19, "messages": 2},
                    "classes.query": {"bytes": 41, "messages": 1},
                    "classes.reply": {"bytes": 113, "messages": 1},
                    "control.stage_report": {"bytes": 1052, "messages": 2},
                    "program.pseudo": {"bytes": 2011, "messages": 1},
                    "program.query": {"bytes": 609, "messages": 2}},
        "by_link": {"student0->supervisor": {"bytes": 1069, "messages": 3},
                    "student0->teacher1": {"bytes": 343, "messages": 2},
                    "student0->teacher2": {"bytes": 307, "messages": 1},
                    "teacher1->student0": {"bytes": 2124, "messages": 2},
                    "teacher1->supervisor": {"bytes": 19, "messages": 1}},
    }


def test_stages_order_numerically_in_the_fleet_totals() -> None:
    led = Ledger("r", RUN, None)
    for stage in (10, 2, 1):
        led.on_send("k", bytes(stage), kind="ack", dst="s", seq=stage, stage=stage, t=0)
    totals = _ledger_totals({"r": json.loads(json.dumps(led.summary()))})
    assert list(totals["by_stage"]) == ["1", "2", "10"]
    assert [v["bytes"] for v in totals["by_stage"].values()] == [1, 2, 10]


def test_the_live_books_equal_the_report_of_the_merged_recording(tmp_path: Path) -> None:
    # Real messages (the project's encoder), each counted by its sender's ledger as the bus
    # does; `fleet report` reads the same books back from the merged fleet.mcap alone.
    plan = [("student0", "teacher1", ClassesQuery(), 1),
            ("teacher1", "student0", ClassesReply(classes=[1, 2, 3], num_classes=9), 1),
            ("student0", "supervisor", stage_report(1, "teacher1", 0.5, 0.25, [1, 2]), 1),
            ("supervisor", "student0", Shutdown(reason="run complete"), 2),
            ("student0", "supervisor", Ack(), 2)]
    robots = tmp_path / "robots"
    ledgers = {r: Ledger(r, RUN, robots) for r in ("student0", "teacher1", "supervisor")}
    seqs = dict.fromkeys(ledgers, 0)
    for src, dst, body, stage in plan:
        payload, kind = envelope.encode_with_kind(body, RUN, src, dst, seqs[src], stage, 5)
        ledgers[src].on_send(f"fleet/{RUN}/{dst}/control", payload, kind=kind, dst=dst,
                             seq=seqs[src], stage=stage, t=5)
        ledgers[dst].on_receive(payload, stage=stage)
        seqs[src] += 1
    for led in ledgers.values():
        led.close()
    books = {r: json.loads((robots / f"{r}.ledger.json").read_text()) for r in ledgers}
    totals = _ledger_totals(books)
    merge(sorted(robots.glob("*.mcap")), tmp_path / "fleet.mcap", {"fleet": {"run_id": RUN}})
    rep = report(tmp_path / "fleet.mcap")
    assert rep["undecodable_messages"] == 0 and rep["total_messages"] == len(plan) == 5
    assert (rep["total_bytes"], rep["total_messages"]) == \
        (totals["total_bytes"], totals["total_messages"])
    assert totals["received_bytes"] == totals["total_bytes"]  # nothing lost on this bus
    for book in ("by_stage", "by_kind", "by_link"):
        assert {k: {"bytes": v["bytes"], "messages": v["messages"]}
                for k, v in rep[book].items()} == totals[book], book
    assert set(totals["by_kind"]) == {"classes.query", "classes.reply", "control.stage_report",
                                      "control.shutdown", "ack"}
