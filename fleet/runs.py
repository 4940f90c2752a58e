"""A finished run, read back for a notebook: its tables as pandas DataFrames, its messages decoded.

    from fleet.runs import open_run
    run = open_run("runs/quickstart")      # a run folder, or a fleet.mcap
    run.stages()                           # one row per stage (CCL), session (DSI), tick (living)
    run.encounters(), run.exchanges()      # who met whom, who learned from whom
    run.robots(), run.ledger("link")       # the robots; bytes by kind, robot, stage or link
    for m in run.messages("control.stage_report"):
        print(m.src, m.body.accuracy)      # the protocol's own body structs

A run folder is read from its `results.json` (written by `fleet up` or `fleet merge`) and its
`fleet.mcap`; a recording alone is enough too: its tables are then rebuilt from the recorded
reports (docs/api.md says which). pandas is an optional extra (`pip install
'ccl-fleet[notebook]'`); everything but the DataFrames works without it. Nothing here writes.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from protocol import live as lv
from protocol.envelope import ProtocolError, decode
from protocol.messages import Body
from recordings.files import SCENARIO_CAP, MiB, read_capped
from recordings.fleet_file import BadRecording, recording_path
from recordings.mcap_io import iter_fleet
from recordings.report import report as recount

if TYPE_CHECKING:
    import pandas as pd

RESULTS_CAP = 256 * MiB
LEDGER_VIEWS = ("kind", "robot", "stage", "link")
# `stages(brief=True)`: the columns a person reads first, per mode.
BRIEF = {
    "ccl": ["student", "strategy", "n", "stage", "teacher", "accuracy", "macro_accuracy",
            "pseudo_samples", "bytes", "message_bytes", "outcome"],
    "dsi": ["node", "session", "date", "admitted", "withheld", "encoding", "message_bytes"],
    "living": ["t", "t_s", "robots", "top1_mean", "top1_sd", "macro_mean", "kt_bytes"],
}


class NotARun(ValueError):
    """The path is neither a run folder nor a fleet recording (the message says what it is)."""


@dataclass(frozen=True)
class Message:
    """One recorded message: where and when it was logged, its envelope, its decoded body."""

    topic: str
    log_time: int  # ns
    kind: str
    src: str
    dst: str
    seq: int
    stage: int
    t: int  # the envelope's send time, ns since the epoch
    size: int  # bytes on the wire
    body: Body  # the kind's msgspec struct (protocol/)


def _pandas():  # -> the pandas module
    try:
        import pandas  # an optional extra: the rest of the module works without it
    except ImportError:
        raise ImportError("the DataFrames of fleet.runs need pandas: pip install "
                          "'ccl-fleet[notebook]'") from None
    return pandas


def _frame(rows: Iterable[dict[str, Any]], columns: list[str] | None = None) -> pd.DataFrame:
    rows = list(rows)
    pd = _pandas()
    return pd.DataFrame(rows) if rows or columns is None else pd.DataFrame(columns=columns)


class Run:
    """A run folder or a recording (see `open_run`)."""

    def __init__(self, folder: Path | None, recording: Path | None,
                 results: dict[str, Any]) -> None:
        self.folder, self.recording, self.results = folder, recording, results

    def __repr__(self) -> str:
        return (f"Run({str(self.folder or self.recording)!r}, mode={self.mode!r}, "
                f"status={self.status!r})")

    # --- what the run was ------------------------------------------------------------------

    @cached_property
    def _meta(self) -> dict[str, dict[str, str]]:
        if self.recording is None:
            return {}
        from mcap.reader import make_reader

        with open(self.recording, "rb") as fh:
            return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}

    @cached_property
    def scenario_text(self) -> str:
        """The scenario as run: the folder's scenario.toml, else the recording's."""
        if self.folder is not None and (self.folder / "scenario.toml").is_file():
            return read_capped(self.folder / "scenario.toml", SCENARIO_CAP,
                               "scenario").decode("utf-8", "replace")
        return self._meta.get("fleet", {}).get("scenario", "")

    @cached_property
    def mode(self) -> str:
        """"ccl" (a sweep too), "dsi" or "living"."""
        for mode in ("living", "dsi"):
            if mode in self.results:
                return mode
        try:
            return str(tomllib.loads(self.scenario_text).get("mode", "ccl"))
        except tomllib.TOMLDecodeError:
            return "ccl"

    @property
    def run_id(self) -> str:
        return str(self.results.get("run_id") or self._meta.get("fleet", {}).get("run_id", ""))

    @property
    def status(self) -> str:
        """results.json's status (ok, failed, ...), or the recording's `outcome` record."""
        return str(self.results.get("status") or self._meta.get("outcome", {}).get(
            "status", "unknown"))

    # --- messages --------------------------------------------------------------------------

    def messages(self, kind: str | Iterable[str] | None = None) -> Iterator[Message]:
        """Every recorded message of these kinds (all when None), in log-time order, decoded;
        a payload that does not decode is skipped (`fleet report` counts them)."""
        if self.recording is None:
            raise NotARun(f"{self.folder}: no fleet.mcap: the run's messages are not there")
        kinds = None if kind is None else {kind} if isinstance(kind, str) else set(kind)
        for rec in iter_fleet(self.recording):
            try:
                env, body = decode(rec.data, max_bytes=max(len(rec.data), 1))
            except ProtocolError:
                continue
            if kinds is None or env.kind in kinds:
                yield Message(rec.topic, rec.log_time, env.kind, env.src, env.dst, env.seq,
                              env.stage, env.t, len(rec.data), body)

    def message_table(self, kind: str | Iterable[str] | None = None) -> pd.DataFrame:
        """One row per message: topic, times, envelope and size (the bodies stay out)."""
        cols = ["topic", "log_time", "kind", "src", "dst", "seq", "stage", "t", "size"]
        return _frame(({c: getattr(m, c) for c in cols} for m in self.messages(kind)), cols)

    def _bodies(self, kind: str) -> list[tuple[Message, dict[str, Any]]]:
        return [(m, msgspec.to_builtins(m.body)) for m in self.messages(kind)]

    # --- tables ----------------------------------------------------------------------------

    def stages(self, brief: bool = False) -> pd.DataFrame:
        """CCL: one row per stage of each student (results.json `stages`: accuracy, macro
        accuracy, pseudo-samples, bytes, outcome, ...; the link report as `link.*` columns).
        DSI: one row per training session a node took in. Living fleet: one row per clock
        tick (fleet mean and sd of top-1 and macro accuracy, robots reporting, cumulative
        bytes). `brief`: only the columns of BRIEF (what a person reads first)."""
        table = self._stages()
        if brief:
            table = table[[c for c in BRIEF[self.mode] if c in table.columns]]
        return table

    def _stages(self) -> pd.DataFrame:
        mode, r = self.mode, self.results
        if mode == "dsi":
            rows = r.get("dsi", {}).get("sessions")
            if rows is None:
                rows = [{"node": m.src, **b} for m, b in self._bodies("control.dsi_session_report")]
            return _frame(rows)
        if mode == "living":
            timeline = r.get("living", {}).get("timeline")
            if timeline is None:
                return self._living_ticks()
            return _frame({k: v for k, v in row.items() if k != "classes_known"}
                          for row in timeline)
        rows = r.get("stages")
        if rows is None:
            rows = [{"student": m.src, **{("bytes" if k == "payload_bytes" else k): v
                                          for k, v in b.items()}}
                    for m, b in self._bodies("control.stage_report")]
        return _frame({**{k: v for k, v in row.items() if k != "link"},
                       **{f"link.{k}": v for k, v in (row.get("link") or {}).items()}}
                      for row in rows)

    def _living_ticks(self) -> pd.DataFrame:
        per_tick: dict[int, list[lv.StatusReport]] = {}
        for m in self.messages(lv.STATUS):
            per_tick.setdefault(m.body.t, []).append(m.body)  # type: ignore[attr-defined]
        pd = _pandas()
        rows = []
        for t, sts in sorted(per_tick.items()):
            acc = pd.Series([s.accuracy for s in sts])
            mac = pd.Series([s.macro_accuracy for s in sts])
            rows.append({"t": t, "robots": len(sts), "top1_mean": acc.mean(),
                         "top1_sd": acc.std(ddof=0), "macro_mean": mac.mean(),
                         "macro_sd": mac.std(ddof=0), "kt_bytes": sum(s.kt_bytes for s in sts),
                         "sent_bytes": sum(s.sent_bytes for s in sts)})
        return _frame(rows)

    def _status_records(self, field: str) -> list[dict[str, Any]]:
        return [{"robot": m.src, **b} for m, body in self._bodies(lv.STATUS)
                for b in body[field]]

    def encounters(self) -> pd.DataFrame:
        """Who met whom. CCL: one row per student-teacher encounter with its link report
        (window, bandwidth, loss, bytes delivered, outcome). Living fleet: one row per time two
        robots were in range (both robots, start and end tick and second, how it ended, bytes
        exchanged, how many exchanges). DSI: no encounters (an empty frame)."""
        mode, r = self.mode, self.results
        if mode == "living":
            enc = r.get("living", {}).get("encounters")
            if enc is None:
                return _frame(self._status_records("encounters"))
            return _frame({**{k: v for k, v in e.items() if k not in ("robots", "exchanges")},
                           "robot_a": e["robots"][0], "robot_b": e["robots"][1],
                           "exchanges": len(e["exchanges"])} for e in enc)
        if mode == "dsi":
            return _frame([], ["robot_a", "robot_b"])
        enc = r.get("encounters")
        if enc is None:
            enc = [{"student": row["student"], "teacher": row["teacher"], "stage": row["stage"],
                    "outcome": row["outcome"], **{k[5:]: v for k, v in row.items()
                                                  if k.startswith("link.")}}
                   for row in self.stages().to_dict("records") if row.get("teacher")]
        return _frame(enc)

    def exchanges(self) -> pd.DataFrame:
        """Who learned from whom: one row per knowledge transfer, student and teacher, with
        pseudo-samples, bytes and outcome. Living fleet: every exchange a robot asked for
        (asked and ended tick). CCL: every stage that met a teacher. DSI: every statistics
        message a node published (src, dst = everyone, count of samples, bytes)."""
        mode, r = self.mode, self.results
        if mode == "living":
            ex = r.get("living", {}).get("exchanges")
            if ex is None:  # the robot that reported an exchange is its student
                return _frame({"student": e["robot"], **{k: v for k, v in e.items()
                                                         if k != "robot"}}
                              for e in self._status_records("exchanges"))
            return _frame(ex)
        if mode == "dsi":
            pub = r.get("dsi", {}).get("messages")
            if pub is None:  # the statistics every node published, from the recording
                pub = [{"src": m.src, "dst": m.dst, "seq": m.seq, "kind": m.kind,
                        "count": getattr(m.body, "count", None), "message_bytes": m.size}
                       for m in self.messages() if m.kind.startswith("stats.")
                       and m.kind not in ("stats.ack", "stats.receipt")]
            return _frame(pub, ["src", "dst", "kind"])
        st = self.stages()
        cols = ["student", "teacher", "stage", "pseudo_samples", "bytes", "message_bytes",
                "outcome"]
        if st.empty:
            return _frame([], cols)
        st = st[st["teacher"].astype(bool)]
        return st[[c for c in cols if c in st.columns]].reset_index(drop=True)

    def robots(self) -> pd.DataFrame:
        """One row per robot process: id, role, session, exit code, and its sent and received
        bytes and messages (the ledger); a living fleet's robots also their first and last
        accuracy and classes known."""
        r = self.results
        by_robot = r.get("ledger", {}).get("by_robot")
        if by_robot is None:
            by_robot = {}
            for m in self.messages():
                row = by_robot.setdefault(m.src, {"sent_bytes": 0, "sent_messages": 0})
                row["sent_bytes"] += m.size
                row["sent_messages"] += 1
        base = {p["id"]: dict(p) for p in r.get("robots", [])}
        if not base:
            plan = self._meta.get("plan", {}).get("json")
            for p in json.loads(plan)["robots"] if plan else []:
                base[p["id"]] = {"id": p["id"], "role": p["role"],
                                 "session": ",".join(p.get("sessions", []))}
        for rid in by_robot:
            base.setdefault(rid, {"id": rid})
        for row in r.get("living", {}).get("robots", []):
            base.setdefault(row["id"], {"id": row["id"]}).update(
                {k: v for k, v in row.items() if k != "id"})
        return _frame(({**row, **by_robot.get(rid, {})} for rid, row in base.items()), ["id"])

    def ledger(self, by: str = "kind") -> pd.DataFrame:
        """Messages and bytes by "kind", "robot", "stage" or "link" (sender->receiver), as
        every robot's ledger counted them (results.json), or recounted from the recording."""
        if by not in LEDGER_VIEWS:
            raise ValueError(f"ledger by {by!r}: choose one of {', '.join(LEDGER_VIEWS)}")
        led = self.results.get("ledger", {}).get(f"by_{by}")
        if led is None:
            if by == "robot":
                return self.robots().set_index("id")[["sent_bytes", "sent_messages"]]
            led = recount(self.recording)[f"by_{by}"]  # type: ignore[arg-type]
        frame = _frame(({by: k, **v} for k, v in led.items()), [by])
        return frame.set_index(by)


def _results(folder: Path) -> dict[str, Any]:
    path = folder / "results.json"
    try:
        data = json.loads(read_capped(path, RESULTS_CAP, "results"))
    except ValueError as e:
        raise NotARun(f"{path}: not a run's results.json ({e})") from None
    if not isinstance(data, dict) or "status" not in data:
        raise NotARun(f"{path}: not a run's results.json (no status)")
    return data


def open_run(path: str | Path) -> Run:
    """A run folder (its results.json, and its fleet.mcap when there) or a fleet recording
    (its results.json too, when the file is a run folder's fleet.mcap); NotARun otherwise."""
    p = Path(path)
    if p.is_dir() and (p / "results.json").is_file():
        rec = p / "fleet.mcap"
        return Run(p, rec if rec.is_file() else None, _results(p))
    try:
        rec = recording_path(p)
    except BadRecording as e:
        raise NotARun(f"{e}, or a run folder with its results.json") from None
    beside = rec.parent / "results.json"
    return Run(rec.parent if beside.is_file() else None, rec,
               _results(rec.parent) if beside.is_file() else {})
