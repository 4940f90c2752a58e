"""Memory of DSI robots: peak RSS and PSS of every process of a DSI fleet run, and whether torch
was ever mapped into a DSI robot. Baseline, measured in the same run: one bare interpreter
that imports torch (what every CCL robot carries) and one that imports numpy and zenoh.

    python -m benchmarks.bench_dsi_memory scenarios/dsi_quick.toml [MORE.toml ...]
        [--out DIR] [--interval 1.0]

Each scenario runs as `fleet up SCENARIO --out DIR/<name> --quiet` in a fresh interpreter; its
robots (found by their `agents.run DIR/<name>/robots/<id>.config.json` command line) and the
supervisor are sampled every `interval` seconds from /proc/<pid>/smaps_rollup. PSS (the
proportional set size) splits the pages shared between processes (the numpy, scipy and zenoh
libraries every robot maps) among them, so the fleet's PSS total is what it really costs.
Writes DIR/<name>/memory.json and prints one markdown row per role.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from benchmarks.common import REPO, load, python
from fleet.deploy.pids import robot_pids


def rollup(pid: int) -> tuple[int, int, int] | None:
    """(RSS, PSS, USS = private pages) in kB of one process, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return None
    vals = {ln.split(":")[0]: int(ln.split()[1]) for ln in text.splitlines()[1:] if ":" in ln}
    return (vals.get("Rss", 0), vals.get("Pss", 0),
            vals.get("Private_Clean", 0) + vals.get("Private_Dirty", 0))


def torch_mapped(pid: int) -> bool:
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def baseline(code: str) -> tuple[int, int]:
    """Peak (RSS, PSS) kB of a fresh interpreter running `code` then sleeping."""
    proc = python(["-c", code + "\nimport time, sys\nprint('ready', flush=True)\n"
                   "time.sleep(2)"], stdout=-1)
    assert proc.stdout is not None
    proc.stdout.readline()
    time.sleep(0.5)
    got = rollup(proc.pid) or (0, 0, 0)
    proc.wait(30)
    return got[0], got[1]


def measure(scenario: Path, out: Path, interval: float) -> dict:
    run_dir = out / scenario.stem
    t0 = time.monotonic()
    proc = python(["-m", "fleet.cli.main", "up", str(scenario), "--out", str(run_dir), "--quiet"])
    peak: dict[str, dict] = {}
    total_peak = {"rss_kb": 0, "pss_kb": 0, "processes": 0}
    loads = []
    while proc.poll() is None:
        pids = {pid: rid for rid, pid in robot_pids(run_dir / "robots").items()}
        pids[proc.pid] = "supervisor"
        rss_sum = pss_sum = n = 0
        for pid, rid in pids.items():
            got = rollup(pid)
            if got is None:
                continue
            rss, pss, uss = got
            rss_sum, pss_sum, n = rss_sum + rss, pss_sum + pss, n + 1
            p = peak.setdefault(rid, {"rss_kb": 0, "pss_kb": 0, "uss_kb": 0, "torch": False})
            p["rss_kb"], p["pss_kb"] = max(p["rss_kb"], rss), max(p["pss_kb"], pss)
            p["uss_kb"] = max(p["uss_kb"], uss)
            if rid != "supervisor" and not p["torch"]:
                p["torch"] = torch_mapped(pid)
        if pss_sum > total_peak["pss_kb"]:
            total_peak = {"rss_kb": rss_sum, "pss_kb": pss_sum, "processes": n}
        loads.append(load())
        time.sleep(interval)
    wall = time.monotonic() - t0
    res = json.loads((run_dir / "results.json").read_text()) if (
        run_dir / "results.json").exists() else {}
    record = {"scenario": str(scenario.relative_to(REPO) if scenario.is_relative_to(REPO)
                              else scenario),
              "exit_code": proc.returncode, "wall_s": round(wall, 1), "robots": peak,
              "fleet_peak": total_peak, "load_first_last": [loads[0], loads[-1]] if loads
              else [], "w_max_rel_diff": res.get("dsi", {}).get("w_max_rel_diff")}
    (run_dir / "memory.json").write_text(json.dumps(record, indent=1))
    return record


def _roles(rec: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for rid, p in rec["robots"].items():
        role = ("supervisor" if rid == "supervisor" else
                "aggregator" if rid.startswith("aggregator") else "DSI node")
        out.setdefault(role, []).append(p)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "bench_dsi_memory")
    ap.add_argument("--interval", type=float, default=1.0)
    args = ap.parse_args(argv)
    torch_b = baseline("import torch")
    bare_b = baseline("import numpy, scipy.linalg, zenoh")
    print(f"baseline (same run): interpreter + torch {torch_b[0] / 1024:.0f} MB RSS / "
          f"{torch_b[1] / 1024:.0f} MB PSS; interpreter + numpy, scipy, zenoh "
          f"{bare_b[0] / 1024:.0f} MB RSS / {bare_b[1] / 1024:.0f} MB PSS")
    print("| scenario | role | processes | peak RSS per process, median / max (MB) | peak PSS "
          "per process, median / max (MB) | peak private (USS), median (MB) | torch mapped | "
          "node PSS / torch baseline PSS | fleet peak RSS / PSS (MB) | wall (s) | exit | "
          "load (first, last) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for sc in args.scenarios:
        rec = measure(sc.resolve(), args.out, args.interval)
        for role, ps in sorted(_roles(rec).items()):
            rss = sorted(p["rss_kb"] / 1024 for p in ps)
            pss = sorted(p["pss_kb"] / 1024 for p in ps)
            uss = sorted(p["uss_kb"] / 1024 for p in ps)
            ratio = (f"{pss[len(pss) // 2] * 1024 / torch_b[1]:.2f}" if role == "DSI node"
                     and torch_b[1] else "")
            fp = rec["fleet_peak"]
            print(f"| {sc.name} | {role} | {len(ps)} | {rss[len(rss) // 2]:.0f} / {rss[-1]:.0f} "
                  f"| {pss[len(pss) // 2]:.0f} / {pss[-1]:.0f} | {uss[len(uss) // 2]:.0f} | "
                  f"{sum(p['torch'] for p in ps)} of {len(ps)} | {ratio} | "
                  f"{fp['rss_kb'] / 1024:.0f} / {fp['pss_kb'] / 1024:.0f} | {rec['wall_s']} | "
                  f"{rec['exit_code']} | {' → '.join(rec['load_first_last'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
