"""Where a CCL condition's time goes: process start, world build, training, programs, distillation.

    python -m benchmarks.profile_ccl_condition [--strategies us rr ...] [--n 10] [--scenario 0]

Runs what one scenario fleet of the sweep runs, in-process and in the order the fleet runs it:
a fresh interpreter's start (timed as a child process that imports what a robot imports),
the world build and the sessions the four robots read, the four supervised models, then
every condition (stage 0 + three encounters) through the engine's `meet`. The engine's
functions are wrapped at run time (nothing measured is changed) and each call's wall and CPU
time (this thread's) is charged to one step. Training is single-threaded, as in the robots.
"""

from __future__ import annotations

import argparse
import resource
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any

from benchmarks.common import load, python

STEPS: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0])  # calls, wall, cpu
_depth = [0]


def charge(owner: Any, attr: str, step: str) -> None:
    """Wrap owner.attr: each outermost call adds its wall and thread-CPU time to `step`."""
    f: Callable[..., Any] = getattr(owner, attr)

    def wrapped(*a: Any, **k: Any) -> Any:
        if _depth[0]:
            return f(*a, **k)  # nested inside another charged step: counted there
        _depth[0] += 1
        w, c = time.perf_counter(), time.thread_time()
        try:
            return f(*a, **k)
        finally:
            s = STEPS[step]
            s[0] += 1
            s[1] += time.perf_counter() - w
            s[2] += time.thread_time() - c
            _depth[0] -= 1

    setattr(owner, attr, wrapped)


def process_start(repeat: int) -> tuple[float, float]:
    """Median wall and mean CPU of a fresh interpreter importing a robot's modules."""
    code = "import agents.run, agents.student, agents.teacher, bus_sim.world"
    walls, cpus = [], []
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        p = python(["-c", code])
        p.wait()
        walls.append(time.perf_counter() - t)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    walls.sort()
    return walls[len(walls) // 2], sum(cpus) / len(cpus)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--strategies", nargs="*",
                    default=["us", "rr", "entropy", "replay", "prior", "mixup", "boundary"])
    ap.add_argument("--n", type=int, nargs="*", default=[10])
    ap.add_argument("--scenario", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hidden", type=int, default=4096)
    ap.add_argument("--grid-size", type=int, default=10)
    ap.add_argument("--grid-classes", choices=["all", "populated"], default="all",
                    help="all: the science run's 100-class grid (scenarios/paper_ccl.toml)")
    ap.add_argument("--start-repeat", type=int, default=3)
    args = ap.parse_args()
    print(f"load average before: {load()}")
    start_wall, start_cpu = process_start(args.start_repeat)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    w, c = time.perf_counter(), time.thread_time()
    from agents.experience import LazySessions
    from agents.learning import mlp
    from agents.learning.ccl import encounter, experiment, pipeline
    from agents.learning.ccl.config import ExperimentConfig, model_inputs
    from agents.learning.ccl.wire import WireEncoding
    from bus_sim.world import World, WorldConfig

    STEPS["imports in this process"] = [1, time.perf_counter() - w, time.thread_time() - c]
    charge(experiment, "train_supervised", "supervised training (4 models, once)")
    charge(encounter, "teacher_serve", "teacher: program + encode")
    charge(encounter, "teacher_answer", "teacher: Prior CPMs + encode")
    charge(encounter, "student_receive", "student: decode + validate")
    charge(encounter, "prior_receive", "student: decode + validate")
    charge(encounter, "prior_queries", "student: Prior queries")
    charge(pipeline, "self_invert", "student: self-inversion I(M)")
    charge(pipeline, "distill", "student: distillation")
    charge(experiment, "evaluate_retention", "student: evaluation (test session)")

    cfg = ExperimentConfig(train=mlp.TrainConfig(hidden=args.hidden))
    w, c = time.perf_counter(), time.thread_time()
    world = World(WorldConfig(grid_size=args.grid_size, grid_classes=args.grid_classes),
                  seed=args.seed)
    sessions = LazySessions(world)
    for i in range(cfg.num_teachers + 1):  # the sessions the scenario's four robots read
        sessions[world.training_dates[(6 * i + args.scenario) % 25]]
    test = world.features(world.test_date)
    model_inputs(test[0], cfg)
    STEPS["world build (4 sessions + test)"] = [1, time.perf_counter() - w,
                                                time.thread_time() - c]
    cache: dict = {}
    C = world.num_classes
    cond_wall: list[float] = []
    for n in args.n:
        for s in args.strategies:
            t = time.perf_counter()
            rows = experiment.run_condition(sessions, test, C, s, n, args.scenario,
                                            seed=args.seed, encoding=WireEncoding(p="f16"),
                                            config=cfg, cache=cache)
            cond_wall.append(time.perf_counter() - t)
            print(f"  {s:9s} N={n:<3d} {cond_wall[-1]:6.2f} s  top-1 after stage "
                  f"{rows[-1]['stage']}: {rows[-1]['accuracy']:.4f}", flush=True)
    total_wall, total_cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    total_wall += start_wall  # one robot's start (median of the repeats), not this process's
    total_cpu += start_cpu
    STEPS["process start (fresh interpreter + imports)"] = [1, start_wall, start_cpu]
    known_w = sum(v[1] for v in STEPS.values())
    known_c = sum(v[2] for v in STEPS.values())
    print(f"load average after: {load()}")
    print(f"|C| = {C}, hidden {args.hidden}, scenario {args.scenario}, "
          f"{len(cond_wall)} conditions (strategies {' '.join(args.strategies)}; N {args.n})")
    print(f"{'step':46s} {'calls':>6s} {'wall s':>8s} {'CPU s':>8s} {'CPU %':>6s} "
          f"{'CPU/cond s':>10s}")
    ncond = len(cond_wall)
    order = sorted(STEPS.items(), key=lambda kv: -kv[1][2])
    for name, (calls, wl, cp) in order + [("other (bookkeeping, numpy glue)",
                                            (0, total_wall - known_w, total_cpu - known_c))]:
        print(f"{name:46s} {int(calls):6d} {wl:8.2f} {cp:8.2f} {100 * cp / total_cpu:6.1f} "
              f"{cp / ncond:10.3f}")
    print(f"{'total':46s} {'':6s} {total_wall:8.2f} {total_cpu:8.2f} {100.0:6.1f}")
    per_cond = sum(v[2] for k, v in STEPS.items() if k.startswith(("teacher", "student")))
    print(f"per condition (stage 0 + 3 encounters): wall {sum(cond_wall) / ncond:.2f} s, "
          f"CPU {per_cond / ncond:.2f} s")


if __name__ == "__main__":
    main()
