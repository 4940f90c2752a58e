"""What a living fleet reported, as results.json's `fleet` section: the timeline, every
encounter (both robots' views merged) and every exchange."""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from protocol import live as lv
from recordings.mcap_io import SPILL_ROWS

# Encounter keys the progress count remembers: both robots' reports of one encounter arrive
# within a tick or two of each other, so older keys cannot recur.
_RECENT_TICKS = 4


class Rows:
    """Rows the supervisor records as the run goes: at most `limit` in memory, the rest
    appended to `path` as JSON lines (None: all in memory), so the book of a run of days is
    bounded and a supervisor that dies leaves what it had recorded readable on disk."""

    def __init__(self, path: Path | None, limit: int = SPILL_ROWS) -> None:
        self.path, self.limit = path, limit
        self._held: list[dict[str, Any]] = []
        self._n = 0
        self._first: dict[str, Any] | None = None
        self._last: dict[str, Any] | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("")  # a run folder holds one run (run_folder.claim)

    def append(self, row: dict[str, Any]) -> None:
        if self._first is None:
            self._first = row
        self._last = row
        self._held.append(row)
        self._n += 1
        if self.path is not None and len(self._held) >= self.limit:
            with open(self.path, "a") as fh:
                fh.writelines(json.dumps(r, separators=(",", ":")) + "\n" for r in self._held)
            self._held = []

    def __len__(self) -> int:
        return self._n

    def __bool__(self) -> bool:
        return self._n > 0

    def first(self) -> dict[str, Any]:
        assert self._first is not None, "no rows"
        return self._first

    def last(self) -> dict[str, Any]:
        assert self._last is not None, "no rows"
        return self._last

    def __iter__(self) -> Iterator[dict[str, Any]]:
        if self.path is not None:
            with open(self.path) as fh:
                for k, line in enumerate(fh, 1):
                    try:
                        yield json.loads(line)
                    except ValueError as e:  # our own file: a torn line is a broken run
                        raise ValueError(f"{self.path}:{k}: not a recorded row: {e}") from None
        yield from self._held


def _mean_sd(v: list[float]) -> tuple[float, float]:
    if not v:
        return 0.0, 0.0
    return statistics.fmean(v), statistics.pstdev(v) if len(v) > 1 else 0.0


class Book:
    """Filled tick by tick from the robots' status reports (the clock's inputs)."""

    def __init__(self, tick_s: float, spill_dir: Path | None = None,
                 limit: int = SPILL_ROWS) -> None:
        """`spill_dir`: where the rows beyond `limit` held go (None: all kept in memory)."""
        self.tick_s = tick_s

        def rows(name: str) -> Rows:
            return Rows(spill_dir / f"supervisor.book.{name}.jsonl" if spill_dir else None,
                        limit)

        self.timeline = rows("timeline")
        self.exchanges = rows("exchanges")
        self.sides = rows("sides")  # one robot's view of one encounter
        self.latest: dict[str, lv.StatusReport] = {}
        self.first: dict[str, lv.StatusReport] = {}
        # for the progress bar: encounters ended so far, counted once from either side
        self.ended = 0
        self._recent: dict[tuple[frozenset[str], int], int] = {}

    def tick(self, t: int, t_s: float, statuses: dict[str, lv.StatusReport],
             roster: list[str]) -> None:
        for robot in sorted(statuses):
            st = statuses[robot]
            self.first.setdefault(robot, st)
            self.latest[robot] = st
            for e in st.exchanges:
                self.exchanges.append({"student": robot, "teacher": e.teacher,
                                       "asked_t": e.asked_t, "asked_s": e.asked_t * self.tick_s,
                                       "arrived_s": e.arrived_s, "ended_t": e.ended_t,
                                       "outcome": e.outcome, "strategy": e.strategy,
                                       "n_used": e.n_used, "p_enc_used": e.p_enc_used,
                                       "pseudo_samples": e.pseudo_samples, "bytes": e.bytes,
                                       "messages": e.messages})
            for e in st.encounters:
                self.sides.append({"robot": robot, "peer": e.peer, "start_t": e.start_t,
                                   "end_t": e.end_t, "start_s": e.start_s, "end_s": e.end_s,
                                   "outcome": e.outcome})
                key = (frozenset((robot, e.peer)), e.start_t)
                if key not in self._recent:
                    self.ended += 1
                self._recent[key] = t
        self._recent = {k: seen for k, seen in self._recent.items() if seen > t - _RECENT_TICKS}
        top1, t1_sd = _mean_sd([s.accuracy for s in statuses.values()])
        macro, m_sd = _mean_sd([s.macro_accuracy for s in statuses.values()])
        self.timeline.append({
            "t": t, "t_s": t_s, "robots": len(statuses), "top1_mean": top1, "top1_sd": t1_sd,
            "macro_mean": macro, "macro_sd": m_sd,
            "classes_known": {r: len(statuses[r].classes) for r in sorted(statuses)},
            "kt_bytes": sum(s.kt_bytes for s in self.latest.values()),
            "sent_bytes": sum(s.sent_bytes for s in self.latest.values())})

    def encounters(self) -> list[dict[str, Any]]:
        """One record per encounter: both robots' views merged, its exchanges and bytes."""
        merged: dict[tuple[str, str, int], dict[str, Any]] = {}
        for s in self.sides:
            a, b = sorted((s["robot"], s["peer"]))
            rec = merged.setdefault((a, b, s["start_t"]), {
                "robots": [a, b], "start_t": s["start_t"], "end_t": s["end_t"],
                "start_s": s["start_s"], "end_s": s["end_s"], "outcome": s["outcome"],
                "seen_by": [], "views_agree": True, "bytes": 0, "exchanges": []})
            rec["seen_by"].append(s["robot"])
            if (s["end_t"], s["outcome"]) != (rec["end_t"], rec["outcome"]):
                rec["views_agree"] = False
                rec["end_t"] = min(rec["end_t"], s["end_t"])
                rec["end_s"] = min(rec["end_s"], s["end_s"])
        by_pair: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for rec in merged.values():
            by_pair.setdefault(tuple(rec["robots"]), []).append(rec)
        for e in self.exchanges:
            pair = tuple(sorted((e["student"], e["teacher"])))
            for rec in by_pair.get(pair, []):  # type: ignore[arg-type]
                if rec["start_t"] <= e["asked_t"] < max(rec["end_t"], rec["start_t"] + 1):
                    rec["exchanges"].append({k: e[k] for k in (
                        "student", "teacher", "asked_t", "outcome", "n_used", "p_enc_used",
                        "pseudo_samples", "bytes")})
                    rec["bytes"] += e["bytes"]
                    break
        return sorted(merged.values(), key=lambda r: (r["start_t"], r["robots"]))

    def learned_from(self) -> list[dict[str, Any]]:
        """Who learned from whom: one edge per (student, teacher) with what it carried."""
        edges: dict[tuple[str, str], dict[str, Any]] = {}
        for e in self.exchanges:
            if e["outcome"] != "learned":
                continue
            d = edges.setdefault((e["student"], e["teacher"]), {
                "student": e["student"], "teacher": e["teacher"], "times": 0,
                "pseudo_samples": 0, "bytes": 0})
            d["times"] += 1
            d["pseudo_samples"] += e["pseudo_samples"]
            d["bytes"] += e["bytes"]
        return sorted(edges.values(), key=lambda d: (d["student"], d["teacher"]))

    def robots(self) -> list[dict[str, Any]]:
        """Each robot's first and last reported accuracy and knowledge."""
        return [{"id": r, "first_t": self.first[r].t, "last_t": s.t,
                 "top1_start": self.first[r].accuracy, "top1_end": s.accuracy,
                 "macro_start": self.first[r].macro_accuracy, "macro_end": s.macro_accuracy,
                 "classes_start": len(self.first[r].classes), "classes_end": len(s.classes),
                 "kt_bytes": s.kt_bytes} for r, s in sorted(self.latest.items())]

    def section(self) -> dict[str, Any]:
        enc = self.encounters()
        outcomes: dict[str, int] = {}
        for e in self.exchanges:
            key = e["outcome"].split(":")[0].split(" (")[0]
            outcomes[key] = outcomes.get(key, 0) + 1
        return {"timeline": list(self.timeline), "encounters": enc,
                "exchanges": list(self.exchanges),
                "learned_from": self.learned_from(), "robots": self.robots(),
                "counts": {"encounters": len(enc), "exchanges": len(self.exchanges),
                           "exchange_outcomes": dict(sorted(outcomes.items()))}}
