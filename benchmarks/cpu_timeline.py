"""Run a command and sample, every second, the cores its process tree keeps busy.

    python -m benchmarks.cpu_timeline [--every 1] [--out timeline.csv] -- fleet up ...

Prints the command's wall time, the CPU time of its whole process tree (user + system, read
from /proc for every descendant, including those that exited: their parents' cutime), the
machine's load average before and after, and how the tree's CPU use was spread over time:
the share of seconds in which it used at least 1.5 of the machine's cores and in which it
used less than one (a stall, e.g. a wave waiting on its slowest fleet). Other users' load
is shown beside it (all cores' busy time minus the tree's), since the machine is shared.
"""

from __future__ import annotations

import argparse
import csv
import os
import resource
import subprocess
import time
from pathlib import Path

from benchmarks.common import load

TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds of the process and its waited-for children)."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = raw[raw.rindex(")") + 2:].split()
    ppid = int(rest[1])
    utime, stime, cutime, cstime = (int(x) for x in rest[11:15])
    return ppid, (utime + stime + cutime + cstime) / TICK


def tree_cpu(root: int) -> float:
    """CPU seconds of `root` and every live descendant (exited ones are in their parents')."""
    stats = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            s = _stat(int(d))
            if s is not None:
                stats[int(d)] = s
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    total, todo = 0.0, [root]
    while todo:
        p = todo.pop()
        if p in stats:
            total += stats[p][1]
        todo.extend(children.get(p, []))
    return total


def machine_busy() -> float:
    """CPU seconds all cores have been busy (not idle, not iowait) since boot."""
    f = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    v = [int(x) for x in f]
    return (sum(v) - v[3] - v[4]) / TICK


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--every", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None, help="write the timeline as CSV")
    ap.add_argument("cmd", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        ap.error("give the command after --")
    cores = os.cpu_count() or 1
    print(f"load average before: {load()}", flush=True)
    t0, m0 = time.monotonic(), machine_busy()
    proc = subprocess.Popen(cmd)
    rows = []
    last_t, last_c, last_m = t0, 0.0, m0
    cpu = 0.0
    while proc.poll() is None:
        time.sleep(args.every)
        now, c, mb = time.monotonic(), tree_cpu(proc.pid), machine_busy()
        if proc.poll() is not None:
            break
        cpu = max(cpu, c)
        dt = now - last_t
        rows.append((round(now - t0, 1), round((c - last_c) / dt, 2),
                     round(max(0.0, (mb - last_m) - (c - last_c)) / dt, 2)))
        last_t, last_c, last_m = now, c, mb
    wall = time.monotonic() - t0
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = max(cpu, r.ru_utime + r.ru_stime)
    other = sum(x[2] for x in rows) / max(1, len(rows))
    busy = [x[1] for x in rows]
    n = max(1, len(busy))
    print(f"load average after: {load()}")
    print(f"exit code {proc.returncode}; wall {wall:.1f} s; CPU of the command's process "
          f"tree {cpu:.1f} s (= {cpu / wall:.2f} cores on average of {cores})")
    print(f"seconds with the tree on >= 1.5 cores: {sum(b >= 1.5 for b in busy) / n:.0%}; "
          f"on < 1 core: {sum(b < 1.0 for b in busy) / n:.0%}; other users' mean: "
          f"{other:.2f} cores")
    if args.out:
        with open(args.out, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "tree_cores", "other_cores"])
            w.writerows(rows)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
