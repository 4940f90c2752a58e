"""Scale on one box: a living fleet of 8 ... 256 robots (scenarios/fleet<N>.toml), poses on
spatial keys against all-to-all discovery.

    python -m benchmarks.bench_scale [--sizes 8 16 32 64 128 256] [--duration S]
                                     [--baseline N] [--against-all N] [--out DIR] [--json FILE]

Runs each scenario with `fleet up` (one at a time; it refuses to start when the machine has
less memory free than the size needs) and reports: the proportional set size (PSS, from
/proc/<pid>/smaps_rollup) of every process of the run — sampled here, once a second, over the
whole process tree of `fleet up` (supervisor, zygote, robots, watchdog) — its peak in total and
per robot; the start-up time (until every robot's liveliness token is up); the wall time of
the simulation per virtual hour; the load average while it ran; the distinct robot pids in
results.json, and that no process of the run is left. `--baseline N` also runs the N-robot
scenario with `zygote = false` (every robot a fresh interpreter), for the per-robot PSS the
zygote saves. `--against-all N` (default 64) also runs the N-robot scenario with
`discovery = "all"` (every robot hears every pose) and prints, from the same benchmark run,
pose deliveries per robot per tick and the wall time per virtual hour of both, their ratio,
and whether encounters and exchanges are identical. `--duration` shortens the virtual time
(the scenarios' own: 1,800 s).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from benchmarks.common import REPO, load

_PSS = re.compile(rb"^Pss:\s+(\d+) kB", re.M)
# Refuse to start a size unless this much is free per robot (measured: 41-60 MB PSS a robot
# forked from the zygote at 64, docs/benchmarks.md).
NEED_MB_PER_ROBOT = 64


def descendants(root: int) -> list[int]:
    """`root` and every process below it (from /proc, by parent pid)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(d))
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


def pss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/smaps_rollup", "rb") as fh:
            m = _PSS.search(fh.read())
    except OSError:
        return 0
    return int(m.group(1)) if m else 0


def available_mb() -> int:
    text = Path("/proc/meminfo").read_text()
    return int(re.search(r"MemAvailable:\s+(\d+)", text).group(1)) // 1024  # type: ignore[union-attr]


def run_size(scenario: Path, out: Path, duration: float | None, zygote: bool,
             discovery: str | None = None) -> dict:
    text = scenario.read_text()
    if duration is not None:
        text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration:g}", text)
    if not zygote:
        text = re.sub(r"(?m)^zygote = .*$", "zygote = false", text)
    if discovery is not None:
        text = re.sub(r"(?m)^discovery = .*\n", "", text)
        text = text.replace("[living]\n", f'[living]\ndiscovery = "{discovery}"\n', 1)
    out.mkdir(parents=True, exist_ok=True)
    sc_path = out / "scenario.in.toml"
    sc_path.write_text(text)
    run_dir = out / "run"
    cmd = [sys.executable, "-m", "fleet.cli.main", "up", str(sc_path), "--out", str(run_dir),
           "--quiet"]
    peak = {"total_kb": 0, "processes": 0}
    loads: list[float] = []
    done = threading.Event()
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=open(out / "fleet.log", "w"), start_new_session=True)

    def sample() -> None:
        while not done.wait(1.0):
            pids = descendants(proc.pid)
            total = sum(pss_kb(p) for p in pids)
            loads.append(os.getloadavg()[0])
            if total > peak["total_kb"]:
                peak.update(total_kb=total, processes=len(pids))

    threading.Thread(target=sample, daemon=True).start()
    try:
        code = proc.wait()
    except BaseException:
        os.killpg(proc.pid, 9)  # never leave a fleet behind
        raise
    finally:
        done.set()
    wall = time.monotonic() - t0
    res = json.loads((run_dir / "results.json").read_text())
    pids = [r["pid"] for r in res["robots"]]
    time.sleep(1.0)
    left = [p for p in pids if Path(f"/proc/{p}").exists()
            and Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]
    f = res["living"]
    mem = f["memory"]
    robots = len(pids)
    d = f.get("discovery", {})
    return {
        "robots": robots, "zygote": zygote, "exit_code": code, "status": res["status"],
        "discovery": ",".join(d.get("mode", [])) or "?",
        "poses_per_robot_tick": d.get("poses_per_robot_tick"), "poses_total": d.get("poses_total"),
        "neighbourhood_mean": d.get("neighbourhood_mean"),
        "wall_split_per_virtual_hour_s": d.get("wall_per_virtual_hour_s"),
        "distinct_pids": len(set(pids)), "processes_left": len(left),
        "peak_total_pss_mb": round(peak["total_kb"] / 1024, 1),
        "peak_processes": peak["processes"],
        "peak_total_pss_mb_in_run": mem.get("peak_total_pss_mb"),
        "robot_pss_mb_median_at_peak": mem.get("robot_pss_mb_at_peak", {}).get("median"),
        "pss_mb_per_robot": round(peak["total_kb"] / 1024 / robots, 1),
        "startup_s": f["wall"]["startup_s"], "simulation_s": f["wall"]["simulation_s"],
        "virtual_s": f["duration_s"], "wall_per_virtual_hour_s": f["wall"]["per_virtual_hour_s"],
        "wall_s": round(wall, 1), "load_mean": round(sum(loads) / max(1, len(loads)), 2),
        "encounters": f["counts"]["encounters"], "exchanges": f["counts"]["exchanges"],
        "exchange_outcomes": f["counts"]["exchange_outcomes"],
        "top1_start": round(f["timeline"][0]["top1_mean"], 3),
        "top1_end": round(f["timeline"][-1]["top1_mean"], 3),
        "top1_end_sd": round(f["timeline"][-1]["top1_sd"], 3),
        "kt_bytes": f["timeline"][-1]["kt_bytes"], "run": str(run_dir),
        "_encounters": f["encounters"], "_exchanges": f["exchanges"]}


def compare(spatial: dict, every: dict) -> dict:
    """Spatial keys against all-to-all on the same scenario, from one benchmark run."""
    same = (spatial["_encounters"] == every["_encounters"]
            and spatial["_exchanges"] == every["_exchanges"])
    return {"robots": spatial["robots"], "identical_encounters_and_exchanges": same,
            "poses_total": [spatial["poses_total"], every["poses_total"]],
            "fewer_poses_x": round(every["poses_total"] / max(1, spatial["poses_total"]), 2),
            "wall_per_virtual_hour_s": [spatial["wall_per_virtual_hour_s"],
                                        every["wall_per_virtual_hour_s"]]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32, 64, 128, 256])
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--baseline", type=int, default=0, help="also run N robots without zygote")
    ap.add_argument("--against-all", type=int, default=64,
                    help="also run N robots with all-to-all discovery (0: not)")
    ap.add_argument("--out", default="/tmp/bench_scale")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    plan = [(n, True, None) for n in args.sizes]
    if args.baseline:
        plan.append((args.baseline, False, None))
    if args.against_all:
        plan.append((args.against_all, True, "all"))
    rows = []
    print(f"load before: {load()}", flush=True)
    for n, zyg, disc in plan:
        free = available_mb()
        if free < NEED_MB_PER_ROBOT * n + 2048:
            print(f"{n} robots: skipped, only {free} MB available", flush=True)
            continue
        scenario = REPO / "scenarios" / f"fleet{n}.toml"
        name = f"fleet{n}{'' if zyg else '-fresh'}{'-' + disc if disc else ''}"
        row = run_size(scenario, Path(args.out) / name, args.duration, zyg, disc)
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "run" and k[0] != "_"}),
              flush=True)
    print("\n| robots | zygote | discovery | exit | pids | left | peak PSS total | PSS / robot "
          "| start-up | wall / virtual h | load | poses / robot / tick (median, max) "
          "| neighbourhood | encounters | exchanges | top-1 start -> end |")
    print("|--:|:-:|:-:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--|")
    for r in rows:
        p = r["poses_per_robot_tick"] or {}
        print(f"| {r['robots']} | {'yes' if r['zygote'] else 'no'} | {r['discovery']} | "
              f"{r['exit_code']} | {r['distinct_pids']} | {r['processes_left']} | "
              f"{r['peak_total_pss_mb'] / 1024:.2f} GiB | {r['pss_mb_per_robot']:.0f} MB | "
              f"{r['startup_s']:.0f} s | {r['wall_per_virtual_hour_s']:.0f} s | "
              f"{r['load_mean']:.1f} | {p.get('median')}, {p.get('max')} | "
              f"{r['neighbourhood_mean']} | {r['encounters']} | {r['exchanges']} | "
              f"{r['top1_start']:.3f} -> {r['top1_end']:.3f} ± {r['top1_end_sd']:.3f} |")
    spatial = {r["robots"]: r for r in rows if r["zygote"] and r["discovery"] == "spatial"}
    for every in (r for r in rows if r["discovery"] == "all"):
        if every["robots"] in spatial:
            print("\nspatial keys against all-to-all:",
                  json.dumps(compare(spatial[every["robots"]], every)), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(
            [{k: v for k, v in r.items() if k[0] != "_"} for r in rows], indent=1))
    return 0 if all(r["exit_code"] == 0 and r["processes_left"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
