"""Small committed summaries of DSI scenario runs: one JSON per run and one markdown table.

    python -m studies.dsi.runs_table RUN_DIR [RUN_DIR ...] [--out docs/results/dsi]
        [--note RUN_DIR=TEXT ...]

Reads each RUN_DIR/results.json (RUN_DIR/memory.json when bench_dsi_memory made the run, and
RUN_DIR/privacy_audit.txt, the output of `python -m fleet.replay.privacy RUN_DIR/fleet.mcap`),
keeps what says whether the run was right — status, faults, W against the centralised W,
counts, accuracy, ledger totals, bytes per statistics kind, wall times — and writes
OUT/run_summaries/<run folder>.json and OUT/runs.md. The recordings (fleet.mcap, up to GBs)
stay out of the repository; the summaries say which command and scenario made them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from studies import REPO

DSI_KEYS = ("topology", "nodes", "dim", "classes", "lam", "fleet_seconds", "w_max_rel_diff",
            "w_rtol", "w_equal", "same_w_everywhere", "pooled_count", "admitted_count",
            "withheld_at_end", "w_admitted_rel_diff", "fleet_accuracy", "centralised_accuracy",
            "fleet_macro_accuracy", "late_joined_after_units", "dense_bytes", "naive_bytes")


def summary(run: Path) -> dict:
    r = json.loads((run / "results.json").read_text())
    d = r["dsi"]
    kinds: dict[str, dict[str, int]] = {}
    for m in d.get("messages", []):
        k = kinds.setdefault(m["kind"], {"messages": 0, "chunks": 0, "bytes": 0})
        k["messages"] += 1
        k["chunks"] += int(m.get("chunks", 1))
        k["bytes"] += int(m["message_bytes"])
    ledger = {k: v for k, v in r["ledger"].items() if not isinstance(v, dict | list)}
    out = {"scenario": r["scenario"], "run_id": r["run_id"], "status": r["status"],
           "wall_seconds": r["wall_seconds"], "faults": r.get("faults", []),
           "robots_exit_codes": {b["id"]: b["exit_code"] for b in r["robots"]},
           "dsi": {k: d.get(k) for k in DSI_KEYS}, "statistics_by_kind": kinds,
           "ledger": ledger, "mcap_messages": r.get("mcap", {}).get("messages")}
    audit = run / "privacy_audit.txt"  # `python -m fleet.replay.privacy RUN/fleet.mcap > ...`
    out["privacy_audit"] = audit.read_text().strip().splitlines() if audit.exists() else None
    if (run / "memory.json").exists():
        mem = json.loads((run / "memory.json").read_text())
        out["memory"] = {"fleet_peak": mem["fleet_peak"], "wall_s": mem["wall_s"]}
    return out


def row(s: dict) -> str:
    d, faults = s["dsi"], s["faults"]
    what = [f"{f['kind']} {f['robot']} after unit {f['stage']}" for f in faults]
    what += [f"{rid} joins after {u} units" for rid, u in (d["late_joined_after_units"]
                                                          or {}).items()]
    kinds = ", ".join(f"{v['messages']} {k}" + (f" ({v['chunks']} chunks)" if v["chunks"] !=
                                               v["messages"] else "") for k, v in
                      sorted(s["statistics_by_kind"].items()))
    audit = s["privacy_audit"][-1].split(": ")[-1] if s["privacy_audit"] else "not run"
    return (f"| {s['scenario']} | {d['topology']} | {d['nodes']} | {d['dim']:,} | "
            f"{'; '.join(what) or '—'} | {s['status']} | {d['w_max_rel_diff']:.2e} | "
            f"{d['same_w_everywhere']} | {d['pooled_count']:,} / {d['admitted_count']:,} | "
            f"{d['fleet_accuracy']:.4f} / {d['centralised_accuracy']:.4f} | {kinds} | "
            f"{s['ledger']['total_bytes']:,} | {d['fleet_seconds']:.0f} / "
            f"{s['wall_seconds']:.0f} | {audit} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "dsi")
    ap.add_argument("--note", action="append", default=[],
                    help="RUN_DIR=TEXT: how that run was made (the command)")
    args = ap.parse_args(argv)
    notes = dict(n.split("=", 1) for n in args.note)
    (args.out / "run_summaries").mkdir(parents=True, exist_ok=True)
    lines = ["# DSI scenario runs (issue 15)", "",
             "Made by `python -m studies.dsi.runs_table " + " ".join(
                 f"runs/{p.name}" if p.parent.name == "runs" else str(p) for p in args.runs)
             + "` from each run's results.json (per run: `run_summaries/<run folder>.json`). "
             "Every run is `fleet up scenarios/<scenario>.toml` on this 2-core machine shared "
             "with other engineers' jobs, unless its note says otherwise. W rel. diff = "
             "max |W_fleet − W_c| / max |W_c| over every W the fleet served (bound 1e-12); "
             "released / admitted = samples in W / samples that passed the labels' filter "
             "(the difference is held back: a class with a single pending sample); accuracy "
             "on every node's test frames, fleet's W / centralised W. The world is "
             "simulated.", "",
             "| scenario | topology | nodes | D | faults | status | W rel. diff | same W "
             "everywhere | released / admitted | accuracy fleet / centralised | statistics "
             "messages | ledger bytes | fleet / wall (s) | privacy audit |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for run in args.runs:
        s = summary(run)
        if str(run) in notes:
            s["note"] = notes[str(run)]
        (args.out / "run_summaries" / f"{run.name}.json").write_text(json.dumps(s, indent=1))
        lines.append(row(s))
    lines += [""] + [f"- {Path(k).name}: {v}" for k, v in notes.items()]
    (args.out / "runs.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
