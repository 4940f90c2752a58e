"""Small committed summaries of DSI scenario runs: one JSON per run and one markdown table.

    python -m studies.dsi.runs_table [RUN_DIR ...] [--run SCENARIO.toml ...]
        [--runs-dir runs] [--out docs/results/dsi] [--note RUN_DIR=TEXT ...]
        [--jobs N | --scheduler tcp://HOST:PORT]

`--run` runs each scenario first, each one task of the studies' engine (studies.engine: `fleet
up` and the privacy audit on a worker of an embedded local cluster or of `--scheduler`); its
results.json, scenario.toml and privacy_audit.txt come back into RUNS-DIR/<scenario name>/ (a
folder already holding an ok run of the same scenario text is reused) and join the table.

Reads each RUN_DIR/results.json (RUN_DIR/memory.json when bench_dsi_memory made the run, and
RUN_DIR/privacy_audit.txt, the output of `python -m fleet.replay.privacy RUN_DIR/fleet.mcap`),
keeps what says whether the run was right — status, faults, W against the centralised W,
counts, accuracy, ledger totals, bytes per statistics kind, wall times — and writes
OUT/run_summaries/<run folder>.json and OUT/runs.md. The recordings (fleet.mcap, up to GBs)
stay out of the repository; the summaries say which command and scenario made them.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tomllib
from pathlib import Path

from fleet.runs import open_run
from studies import REPO, engine

DSI_KEYS = ("topology", "nodes", "dim", "classes", "lam", "fleet_seconds", "w_max_rel_diff",
            "w_rtol", "w_equal", "same_w_everywhere", "pooled_count", "admitted_count",
            "withheld_at_end", "w_admitted_rel_diff", "fleet_accuracy", "centralised_accuracy",
            "fleet_macro_accuracy", "late_joined_after_units", "dense_bytes", "naive_bytes")


def summary(run: Path) -> dict:
    opened = open_run(run)
    r = opened.results
    d = r["dsi"]
    kinds: dict[str, dict[str, int]] = {}
    for m in opened.exchanges().to_dict("records"):  # a DSI run's statistics messages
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


def run_task(ctx: engine.RunContext, name: str, text: str) -> dict[str, bytes]:
    """One DSI run on an engine worker: `fleet up`, then the privacy audit of its recording
    (which stays on the worker); what the table reads comes back."""
    out = ctx.fleet_up(name, text)
    code = ctx.run([sys.executable, "-m", "fleet.replay.privacy", str(out / "fleet.mcap")],
                   "privacy.log", check=False)
    if code not in (0, 1):  # 1: violations, which the table shows; anything else: no audit
        raise engine.RunFailed(f"{name}: the privacy audit exited {code}",
                               engine.tail(ctx.scratch / "privacy.log"))
    audit = (ctx.scratch / "privacy.log").read_text().replace(f"{out}/", "")
    return {"results.json": (out / "results.json").read_bytes(),
            "scenario.toml": (out / "scenario.toml").read_bytes(),
            "privacy_audit.txt": audit.encode()}


def finished(run_dir: Path, text: str) -> bool:
    """The folder holds an ok run of this scenario text, with its audit."""
    try:
        return ((run_dir / "scenario.toml").read_text() == text
                and (run_dir / "privacy_audit.txt").is_file()
                and json.loads((run_dir / "results.json").read_text()).get("status") == "ok")
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def run_scenarios(paths: list[Path], runs: Path, *, scheduler: str | None,
                  jobs: int) -> tuple[list[Path], list[engine.Outcome]]:
    """Run these DSI scenarios on the engine into RUNS/<name>/; (run folders, failures)."""
    tasks = []
    for p in paths:
        text = p.read_text()
        name = str(tomllib.loads(text).get("name") or p.stem)
        tasks.append(engine.Task(name, run_task, (name, text), runs / name,
                                 done=functools.partial(finished, text=text)))
    runs.mkdir(parents=True, exist_ok=True)
    outcomes = engine.run_plan(tasks, scheduler=scheduler, jobs=jobs, title="dsi-runs")
    return ([t.dest for t in tasks], [o for o in outcomes if o.status not in ("ok", "skipped")])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--run", nargs="+", type=Path, default=[], metavar="SCENARIO.toml",
                    help="run these DSI scenarios first (on the engine) and add them")
    ap.add_argument("--runs-dir", type=Path, default=Path("runs"),
                    help="where the runs of --run come back (default runs/)")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "dsi")
    ap.add_argument("--note", action="append", default=[],
                    help="RUN_DIR=TEXT: how that run was made (the command)")
    engine.add_arguments(ap)
    args = ap.parse_args(argv)
    if not args.runs and not args.run:
        ap.error("name run folders, or scenarios to run with --run")
    notes = dict(n.split("=", 1) for n in args.note)
    if args.run:
        try:
            ran, failed = run_scenarios(args.run, args.runs_dir, scheduler=args.scheduler,
                                        jobs=args.jobs or 1)
        except (engine.EngineError, OSError, tomllib.TOMLDecodeError) as e:
            print(f"runs_table: {e}", file=sys.stderr)
            return 2
        if failed:
            print("\n".join(engine.summary_lines(failed)), file=sys.stderr)
            return 1
        args.runs += ran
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
