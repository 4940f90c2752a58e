"""Reading a scenario at the 1 MiB cap: wall time and peak RSS of `fleet check` on a file of
one dotted key (refused by the key bounds), of many 15-part keys and of many tables (both
parsed), against a small valid scenario measured in the same run (fresh processes)."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from recordings.files import SCENARIO_CAP

CASES = {
    "quickstart (baseline)": None,
    "one dotted key of 1 MiB": lambda: 'name = "x"\n' + "a." * ((SCENARIO_CAP - 40) // 2)
    + "a = 1\n",
    "1 MiB of 15-part keys": lambda: 'name = "x"\n' + "".join(
        ".".join(f"k{i}_{j}" for j in range(15)) + " = 1\n" for i in range(7800)),
    "1 MiB of tables": lambda: 'name = "x"\n' + "".join(f"[t{i}]\nx=1\n" for i in range(78000)),
}


def measure(path: Path | None) -> tuple[float, int, int]:
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, "-m", "fleet.cli.main", "check"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd + ([str(path)] if path else []), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return wall, int(out.stderr.strip().splitlines()[-1]) // 1024, out.returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        files = {}
        for name, make in CASES.items():
            if make is not None:
                files[name] = Path(tmp) / f"{len(files)}.toml"
                files[name].write_text(make())
        base = min(measure(None)[0] for _ in range(args.rounds))
        print(f"{'case':<28} {'wall s':>7} {'x base':>7} {'peak RSS MB':>12} exit")
        for name in CASES:
            runs = [measure(files.get(name)) for _ in range(args.rounds)]
            wall = min(r[0] for r in runs)
            print(f"{name:<28} {wall:7.2f} {wall / base:7.2f} {max(r[1] for r in runs):12d} "
                  f"{runs[0][2]}")


if __name__ == "__main__":
    main()
