"""The same CCL conditions in-process (no bus) and through the fleet (4 processes, Zenoh, MCAP).

    python -m benchmarks.bench_fleet_vs_inprocess [--strategies rr,entropy] [--n 10] [--hidden 4096]

Both runs do the same learning (the numbers are asserted equal), one scenario, in the same
session of this script, so the printed ratio is measured under the same machine load.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--strategies", default="rr,entropy")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--hidden", type=int, default=4096)
    ap.add_argument("--scenario", type=int, default=0)
    args = ap.parse_args()
    strategies = args.strategies.split(",")

    from agents.experience import LazySessions
    from agents.learning.ccl.experiment import ExperimentConfig, run_condition
    from agents.learning.ccl.wire import WireEncoding
    from agents.learning.mlp import TrainConfig
    from bus_sim.world import World, WorldConfig

    t0 = time.perf_counter()
    world = World(WorldConfig(), seed=0)
    sessions = LazySessions(world)
    test = world.features(world.test_date)
    cfg = ExperimentConfig(train=TrainConfig(hidden=args.hidden))
    cache: dict = {}
    local = {}
    for s in strategies:
        for r in run_condition(sessions, test, world.num_classes, s, args.n, args.scenario,
                               seed=0, encoding=WireEncoding(p="f16"), config=cfg, cache=cache):
            local[(s, r["stage"])] = r["accuracy"]
    t_local = time.perf_counter() - t0

    toml = f"""
name = "bench"
seed = 0
[sweep]
strategies = {strategies!r}
n = [{args.n}]
scenarios = [{args.scenario}]
upper_bound = false
[learning]
hidden = {args.hidden}
""".replace("'", '"')
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(toml)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fleet.cli.main", "up", str(path), "--out",
                        str(Path(tmp) / "run"), "--quiet"], check=True)
        t_fleet = time.perf_counter() - t0
        with open(Path(tmp) / "run" / "results.csv") as fh:
            fleet = {(r["strategy"], int(r["stage"])): float(r["accuracy"])
                     for r in csv.DictReader(fh)}
    same = fleet == local
    print(f"{len(strategies)} conditions (N={args.n}, hidden {args.hidden}, scenario "
          f"{args.scenario}); identical accuracies: {same}")
    print(f"in-process : {t_local:7.1f} s")
    print(f"fleet      : {t_fleet:7.1f} s  (4 robot processes: start-up, world, training, "
          "bus, MCAP)")
    print(f"ratio fleet/in-process: {t_fleet / t_local:.2f}")
    if not same:
        sys.exit("the fleet and the in-process engine disagree")


if __name__ == "__main__":
    main()
