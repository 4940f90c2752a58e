"""Assemble a run folder: merge the robots' MCAP logs into fleet.mcap and write results.json."""

from __future__ import annotations

import json
import time
from collections import defaultdict
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from fleet.view_meta import records as view_records
from protocol import PROTOCOL_VERSION
from recordings.fingerprint import fingerprint_id, numeric_fingerprint
from recordings.mcap_io import merge

if TYPE_CHECKING:
    from fleet.run_types import RunState
    from fleet.scenario import Scenario


def package_version() -> str:
    try:
        return version("ccl-fleet")
    except PackageNotFoundError:
        return "0+unknown"


def write_results(sc: Scenario, text: str, state: RunState,
                  sections: Callable[[], dict[str, object]] | None = None) -> dict[str, object]:
    """Merge the robots' logs into fleet.mcap, then write results.json; `sections` adds the
    mode's own parts (computed after the merge, so they may read fleet.mcap)."""
    robots_dir = state.out_dir / "robots"
    ledgers = {}
    for path in sorted(robots_dir.glob("*.ledger.json")):
        try:
            data = json.loads(path.read_text())
            ledgers[data["robot"]] = data
        except (OSError, ValueError, KeyError) as e:
            state.failures.append({"robot": path.stem, "error": f"unreadable ledger: {e}"})
    parts = sorted(robots_dir.glob("*.mcap"))
    fp = numeric_fingerprint()
    meta = {"fleet": {"scenario": text, "seed": str(sc.seed), "version": package_version(),
                      "protocol_version": str(PROTOCOL_VERSION), "run_id": state.run_id,
                      "name": sc.name, "fingerprint": json.dumps(fp, sort_keys=True)}}
    if state.conditions:
        meta["fleet"]["conditions"] = json.dumps(state.conditions)
    meta.update(view_records(sc, state))  # plan, campus, outcome: the recording explains itself
    merged = merge(parts, state.out_dir / "fleet.mcap", meta)
    ledger = _ledger_totals(ledgers)
    exits = {p.id: p.exit_code() for p in state.robots}
    for f in state.faults:
        if f.get("robot"):
            f["robot_exit_code"] = exits.get(f["robot"])
    results: dict[str, object] = {
        "scenario": sc.name,
        "run_id": state.run_id,
        "seed": sc.seed,
        "version": package_version(),
        "protocol_version": PROTOCOL_VERSION,
        "fingerprint": fp,
        "fingerprint_id": fingerprint_id(fp),
        "status": state.status,
        "wall_seconds": round(time.monotonic() - state.started, 3),
        "robots": [{"id": p.id, "role": p.cfg.role, "pid": p.pid, "session": p.cfg.session,
                    "exit_code": p.exit_code(), "log": str(p.log_path.relative_to(state.out_dir))}
                   for p in state.robots] + [a.entry(state.out_dir) for a in state.adopted],
        "stages": state.stages,
        "ledger": ledger,
        "mcap": {"path": "fleet.mcap", "messages": merged["messages"],
                 "bytes": merged["bytes"], "incomplete_parts": merged["incomplete_parts"]},
        "failures": state.failures,
        "faults": state.faults,
        **(sections() if sections is not None else {}),
        "encounters": [{"student": r.get("student"), "teacher": r["teacher"],
                        "stage": r["stage"], "strategy": r.get("strategy"), "n": r.get("n"),
                        "n_used": r.get("n_used"), "p_enc_used": r.get("p_enc_used"),
                        "outcome": r.get("outcome"), **_link_fields(r.get("link") or {})}
                       for r in state.stages if r["stage"] > 0],
    }
    path = state.out_dir / "results.json"
    path.write_text(json.dumps(results, indent=1))
    return results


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
        "by_robot": per_robot,
        "by_stage": dict(sorted(per_stage.items(), key=lambda kv: int(kv[0]))),
        "by_kind": dict(sorted(per_kind.items())),
        "by_link": dict(sorted(links.items())),
    }
