"""Per-process ledger: counts every message on send and on receipt, and logs sends to MCAP."""

from __future__ import annotations

import json
import os
import threading
import time
from collections import defaultdict
from pathlib import Path

from recordings.mcap_io import (
    EXCHANGES,
    INPUTS,
    ROBOT_CHUNK_BYTES,
    SPILL_ROWS,
    McapLog,
    exchanges_record,
    inputs_record,
    part_name,
)


def _zero() -> dict[str, int]:
    return {"messages": 0, "bytes": 0}


class Ledger:
    """What one robot sent and received, byte for byte.

    Each sender logs the messages it sends (exactly the payload bytes handed to the bus), so
    the merged fleet log holds every message exactly once; receipts are only counted.
    """

    def __init__(self, robot: str, run: str, out_dir: str | Path | None, *,
                 chunk_size: int = ROBOT_CHUNK_BYTES) -> None:
        self.robot = robot
        self.run = run
        self.sent = _zero()
        self.received = _zero()
        self.rejected = _zero()  # received payloads refused before or during decoding
        # ... and why: "undecodable", or a sender that is not who it claims or may not
        # (bus_sim.bus: a publication's sender is its key's robot and a member of the run,
        # control is the supervisors'). Counted from transport threads too, hence the lock.
        self.rejected_why: dict[str, dict[str, int]] = defaultdict(_zero)
        self.lost = _zero()  # messages the simulated link lost (sent, never received)
        # Traffic with clients outside the run (status queries, a plain client, `fleet down`):
        # counted here only, never in sent/received and never logged, so that the run's books
        # (sent = received + lost) and its recording are the fleet's alone. Counted from the
        # transport's thread too (status), hence the lock.
        self.outside = {"received": _zero(), "sent": _zero()}
        self._outside_lock = threading.Lock()
        self.by_stage: dict[int, dict[str, int]] = defaultdict(
            lambda: {"sent_messages": 0, "sent_bytes": 0, "received_messages": 0,
                     "received_bytes": 0}
        )
        self.by_kind: dict[str, dict[str, int]] = defaultdict(_zero)
        self.links: dict[str, dict[str, int]] = defaultdict(_zero)  # "src->dst", sends only
        self._link_of: dict[str, dict[str, int]] = {}  # dst -> its entry in links
        # (request seq, (replier, reply seq) or None): what answered each request sent.
        self.exchanges: list[tuple[int, tuple[str, int] | None]] = []
        # (sender, seq) of every message handled, in the order handled: a replay feeds these.
        self.inputs: list[tuple[str, int]] = []
        # What a role adds to its `<robot>.ledger.json` (a living robot: what discovery cost).
        self.extra: dict[str, object] = {}
        self._spilled = {EXCHANGES: 0, INPUTS: 0}  # parts already written to the log
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self._log: McapLog | None = None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._log = McapLog(self.out_dir / f"{robot}.mcap", chunk_size=chunk_size)
            self._log.metadata("robot", {"id": robot, "run": run, "pid": str(os.getpid())})

    def on_send(self, key: str, payload: bytes, *, kind: str, dst: str, seq: int, stage: int,
                t: int, log_time: int | None = None) -> None:
        """Count a sent payload and log it; `log_time` (ns) defaults to now."""
        n = len(payload)
        self.sent["messages"] += 1
        self.sent["bytes"] += n
        st = self.by_stage[stage]
        st["sent_messages"] += 1
        st["sent_bytes"] += n
        self.by_kind[kind]["messages"] += 1
        self.by_kind[kind]["bytes"] += n
        link = self._link_of.get(dst)
        if link is None:  # the "src->dst" entry, looked up once per peer
            link = self._link_of[dst] = self.links[f"{self.robot}->{dst}"]
        link["messages"] += 1
        link["bytes"] += n
        if self._log is not None:
            self._log.write(key, payload, log_time=time.time_ns() if log_time is None else log_time,
                            publish_time=t, seq=seq)

    def on_receive(self, payload: bytes, *, stage: int | None) -> None:
        """Count a received payload; stage None means it could not be decoded."""
        n = len(payload)
        if stage is None:
            self.on_rejected(payload, "undecodable")
            return
        self.received["messages"] += 1
        self.received["bytes"] += n
        st = self.by_stage[stage]
        st["received_messages"] += 1
        st["received_bytes"] += n

    def on_rejected(self, payload: bytes, why: str) -> None:
        """A received message refused before any handler saw it (it changes no state)."""
        with self._outside_lock:
            for book in (self.rejected, self.rejected_why[why]):
                book["messages"] += 1
                book["bytes"] += len(payload)

    def on_lost(self, payload: bytes) -> None:
        """A message the link model lost in transit (counted once, by whoever learns it)."""
        self.lost["messages"] += 1
        self.lost["bytes"] += len(payload)

    def on_outside(self, received: bytes, sent: bytes | None) -> None:
        """A request (or publication: no reply) from outside the run and our reply to it,
        kept apart from the books."""
        with self._outside_lock:
            for side, payload in (("received", received), ("sent", sent)):
                if payload is not None:
                    self.outside[side]["messages"] += 1
                    self.outside[side]["bytes"] += len(payload)

    def on_exchange(self, request: tuple[str, int] | None,
                    reply: tuple[str, int] | None) -> None:
        """A request of ours went out and this message (None: nothing) came back for it."""
        if request is not None and request[0] == self.robot:
            self.exchanges.append((request[1], reply))
            if len(self.exchanges) >= SPILL_ROWS and self._log is not None:
                self._spill(EXCHANGES, exchanges_record(self.exchanges))
                self.exchanges = []

    def on_input(self, src: str, seq: int) -> None:
        """A received query or publication was handed to its handler (in this order)."""
        self.inputs.append((src, seq))
        if len(self.inputs) >= SPILL_ROWS and self._log is not None:
            self._spill(INPUTS, inputs_record(self.inputs))
            self.inputs = []

    def _spill(self, name: str, record: dict[str, str]) -> None:
        """Write the rows held so far to the log as the next part (mcap_io.SPILL_ROWS)."""
        assert self._log is not None
        self._log.metadata(part_name(name, self._spilled[name]), record)
        self._spilled[name] += 1

    def summary(self) -> dict[str, object]:
        return {
            "robot": self.robot,
            "run": self.run,
            "sent": dict(self.sent),
            "received": dict(self.received),
            "rejected": dict(self.rejected),
            "rejected_why": {k: dict(v) for k, v in sorted(self.rejected_why.items())},
            "lost": dict(self.lost),
            "outside": {k: dict(v) for k, v in self.outside.items()},
            "by_stage": {str(k): dict(v) for k, v in sorted(self.by_stage.items())},
            "by_kind": {k: dict(v) for k, v in sorted(self.by_kind.items())},
            "links": {k: dict(v) for k, v in sorted(self.links.items())},
            **({"extra": dict(self.extra)} if self.extra else {}),
        }

    def close(self) -> None:
        """Finish the MCAP file and write `<robot>.ledger.json` (atomically)."""
        if self._log is not None:
            self._log.metadata(EXCHANGES, exchanges_record(self.exchanges))
            self._log.metadata(INPUTS, inputs_record(self.inputs))
            self._log.close()
        if self.out_dir is not None:
            path = self.out_dir / f"{self.robot}.ledger.json"
            tmp = path.with_suffix(".tmp")
            try:
                tmp.write_text(json.dumps(self.summary(), indent=1))
                os.replace(tmp, path)
            except OSError:
                tmp.unlink(missing_ok=True)  # no 0-byte leftover when the disk is full
                raise
