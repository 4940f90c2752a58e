"""Assemble a run folder: merge the robots' MCAP logs into fleet.mcap and write results.json."""

from __future__ import annotations

import json
import subprocess
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from agents.plugins import package_version
from fleet.deploy.launcher import exit_text
from fleet.scenario.plugins import used as plugins_used
from fleet.view.records import records as view_records
from protocol import PROTOCOL_VERSION
from recordings.files import MiB, read_capped
from recordings.fingerprint import fingerprint_id, numeric_fingerprint
from recordings.mcap_io import merge, replace_durably

if TYPE_CHECKING:
    from fleet.run.context import RunState
    from fleet.scenario import Scenario


class ResultsNotWritten(OSError):
    """results.json could not be written (a full disk, say); `results` is what it would hold."""

    def __init__(self, path: Path, error: OSError, results: dict[str, object]) -> None:
        super().__init__(error.errno, f"{path}: results.json not written: {error.strerror}")
        self.results = results


def code_commit() -> str:
    """The git commit of the code that runs (a checkout's HEAD, " (with uncommitted changes)"
    when its tracked files differ; "unknown" outside a checkout): every result states it."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                  text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    head = git("rev-parse", "HEAD") or "unknown"
    dirty = head != "unknown" and git("status", "--porcelain", "--untracked-files=no")
    return head + (" (with uncommitted changes)" if dirty else "")


def write_results(sc: Scenario, text: str, state: RunState,
                  sections: Callable[[], dict[str, object]] | None = None,
                  name: str = "results.json") -> dict[str, object]:
    """Merge the robots' logs into fleet.mcap, then write results.json (or `name`); `sections`
    adds the mode's own parts (computed after the merge, so they may read fleet.mcap)."""
    robots_dir = state.out_dir / "robots"
    ledgers = {}
    for path in sorted(robots_dir.glob("*.ledger.json")):
        try:
            data = json.loads(read_capped(path, 16 * MiB, "ledger"))
            _ledger_totals({"check": data})  # the shape every ledger has
            ledgers[str(data["robot"])] = data
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            state.failures.append({"robot": path.stem, "error": f"unreadable ledger: {e}"})
    parts = sorted(robots_dir.glob("*.mcap"))
    fp = numeric_fingerprint()
    meta = {"fleet": {"scenario": text, "seed": str(sc.seed), "version": package_version(),
                      "protocol_version": str(PROTOCOL_VERSION), "run_id": state.run_id,
                      "name": sc.name, "fingerprint": json.dumps(fp, sort_keys=True)}}
    if state.conditions:
        meta["fleet"]["conditions"] = json.dumps(state.conditions)
    plugins = plugins_used(sc)  # what a replay must have installed (fleet replay says)
    meta["fleet"]["plugins"] = json.dumps(plugins)
    # plan, campus, outcome: the recording explains itself
    meta.update(view_records(sc, [p.cfg for p in [*state.robots, *state.adopted]],
                             state.status, state.failures))
    try:
        merged = merge(parts, state.out_dir / "fleet.mcap", meta)
    except OSError as e:  # a full disk: the previous fleet.mcap (if any) is left untouched
        merged = {"messages": 0, "bytes": 0, "incomplete_parts": [], "error": e.strerror}
        state.status = "failed" if state.status == "ok" else state.status
        state.failures.append({"robot": None, "error": f"fleet.mcap not written: {e.strerror}; "
                               "the robots' logs in robots/ are intact: `fleet merge "
                               f"{state.out_dir}` assembles it once there is room"})
    ledger = _ledger_totals(ledgers)
    exits = {p.id: p.exit_code() for p in state.robots}
    for f in state.faults:
        if f.get("robot"):
            f["robot_exit_code"] = exits.get(f["robot"])
    try:
        extra = sections() if sections is not None and "error" not in merged else {}
    except (OSError, ValueError) as e:  # they read fleet.mcap
        extra = {}
        state.failures.append({"robot": None, "error": f"results sections not computed: {e}"})
    results: dict[str, object] = {
        "scenario": sc.name,
        "run_id": state.run_id,
        "seed": sc.seed,
        "version": package_version(),
        "commit": code_commit(),
        "protocol_version": PROTOCOL_VERSION,
        "fingerprint": fp,
        "fingerprint_id": fingerprint_id(fp),
        "plugins": plugins,
        "status": state.status,
        "wall_seconds": round(time.monotonic() - state.started, 3),
        "robots": [{"id": p.id, "role": p.cfg.role, "pid": p.pid, "session": p.cfg.session,
                    "exit_code": p.exit_code(), "log": str(p.log_path.relative_to(state.out_dir))}
                   for p in state.robots] + [a.entry(state.out_dir) for a in state.adopted],
        "stages": state.stages,
        "ledger": ledger,
        "mcap": {"path": "fleet.mcap" if "error" not in merged else None,
                 "messages": merged["messages"], "bytes": merged["bytes"],
                 "incomplete_parts": merged["incomplete_parts"]},
        "failures": state.failures,
        **({"traceback": state.traceback} if state.traceback else {}),
        "faults": state.faults,
        **extra,
        "encounters": [{"student": r.get("student"), "teacher": r["teacher"],
                        "stage": r["stage"], "strategy": r.get("strategy"), "n": r.get("n"),
                        "n_used": r.get("n_used"), "p_enc_used": r.get("p_enc_used"),
                        "outcome": r.get("outcome"), **_cause(r, exits),
                        **_link_fields(r.get("link") or {})}
                       for r in state.stages if r["stage"] > 0],
    }
    write_json(state.out_dir / name, results)
    return results


def write_json(path: Path, results: dict[str, object]) -> None:
    """Write beside `path`, sync, rename: a full disk never leaves a truncated results.json
    (the previous one, if any, stays); ResultsNotWritten says so."""
    tmp = path.with_name(path.name + ".partial")
    try:
        tmp.write_text(json.dumps(results, indent=1))
        replace_durably(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise ResultsNotWritten(path, e, results) from None


def _cause(row: dict, exits: dict[str, int | None]) -> dict[str, str]:
    """An encounter that got no answer from a teacher that died: say that it died (the
    student only knows that no reply came within its query timeout)."""
    teacher, outcome = row.get("teacher"), str(row.get("outcome") or "")
    code = exits.get(teacher) if teacher else None
    if outcome.startswith("BusUnavailable") and code not in (None, 0):
        return {"cause": f"{teacher} exited with code {exit_text(code)}"}
    return {}


def _link_fields(link: dict) -> dict[str, object]:
    keep = ("window_s", "bandwidth_bps", "latency_s", "loss", "bytes_delivered",
            "messages_delivered", "messages_lost", "retries", "virtual_time_s", "window_closed")
    return {k: link.get(k) for k in keep}


def _ledger_totals(ledgers: dict[str, dict]) -> dict[str, object]:
    """Fleet totals from every process's own counts (senders and receivers separately)."""
    per_robot = {}
    per_stage: dict[str, dict[str, int]] = defaultdict(lambda: {"bytes": 0, "messages": 0})
    per_kind: dict[str, dict[str, int]] = defaultdict(lambda: {"bytes": 0, "messages": 0})
    links: dict[str, dict[str, int]] = defaultdict(lambda: {"bytes": 0, "messages": 0})
    sent_b = sent_m = recv_b = recv_m = lost_b = lost_m = 0
    outside: dict[str, dict[str, int]] = defaultdict(lambda: {"bytes": 0, "messages": 0})
    rejected: dict[str, dict[str, int]] = defaultdict(lambda: {"bytes": 0, "messages": 0})
    for robot, d in sorted(ledgers.items()):
        per_robot[robot] = {"sent_bytes": d["sent"]["bytes"],
                            "sent_messages": d["sent"]["messages"],
                            "received_bytes": d["received"]["bytes"],
                            "received_messages": d["received"]["messages"],
                            "rejected_messages": d["rejected"]["messages"]}
        sent_b += d["sent"]["bytes"]
        sent_m += d["sent"]["messages"]
        recv_b += d["received"]["bytes"]
        recv_m += d["received"]["messages"]
        lost_b += d.get("lost", {}).get("bytes", 0)
        lost_m += d.get("lost", {}).get("messages", 0)
        for why, s in d.get("rejected_why", {}).items():  # refused before any handler
            rejected[why]["bytes"] += s["bytes"]
            rejected[why]["messages"] += s["messages"]
        for side, s in d.get("outside", {}).items():  # kept apart from the books above
            outside[side]["bytes"] += s["bytes"]
            outside[side]["messages"] += s["messages"]
        for stage, s in d["by_stage"].items():
            per_stage[stage]["bytes"] += s["sent_bytes"]
            per_stage[stage]["messages"] += s["sent_messages"]
        for kind, s in d["by_kind"].items():
            per_kind[kind]["bytes"] += s["bytes"]
            per_kind[kind]["messages"] += s["messages"]
        for link, s in d["links"].items():
            links[link]["bytes"] += s["bytes"]
            links[link]["messages"] += s["messages"]
    return {
        "total_bytes": sent_b,
        "total_messages": sent_m,
        "received_bytes": recv_b,
        "received_messages": recv_m,
        "lost_bytes": lost_b,
        "lost_messages": lost_m,
        "outside": dict(sorted(outside.items())),
        "rejected": dict(sorted(rejected.items())),
        "by_robot": per_robot,
        "by_stage": dict(sorted(per_stage.items(), key=lambda kv: int(kv[0]))),
        "by_kind": dict(sorted(per_kind.items())),
        "by_link": dict(sorted(links.items())),
    }
