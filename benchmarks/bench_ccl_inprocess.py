"""In-process CCL timing: one distillation at the protocol's largest size, and whole conditions.

Run: python -m benchmarks.bench_ccl_inprocess [--world] [--strategies rr boundary] [--n 20]
  --world uses bus_sim.world.World(seed) features (the project's simulated NCLT campus);
  without it, synthetic CPM sessions (agents.learning.ccl.synthetic) are used.
Baseline in the same run: supervised training of one K = 10-class model.
All training is single-threaded (torch.set_num_threads(1) inside agents.learning.mlp).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from agents.learning.ccl.base import ProgramRequest
from agents.learning.ccl.experiment import (
    ExperimentConfig,
    build_teacher,
    model_data,
    run_condition,
)
from agents.learning.ccl.registry import run_program
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.mlp import TrainConfig, distill, train_supervised


class _LazyWorld(Sequence):
    """World sessions in date order, built only when a condition reads them."""

    def __init__(self, world) -> None:
        self.w, self.dates, self._c = world, list(world.training_dates), {}

    def __len__(self) -> int:
        return len(self.dates)

    def __getitem__(self, i):  # type: ignore[override]
        if i not in self._c:
            self._c[i] = self.w.features(self.dates[i])
        return self._c[i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--world", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strategies", nargs="*", default=["rr", "boundary"])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--scenario", type=int, default=0)
    ap.add_argument("--scenarios", type=int, nargs="*", default=None,
                    help="run the conditions for these scenarios (default: --scenario)")
    ap.add_argument("--skip-distill", action="store_true")
    ap.add_argument("--joint", action="store_true",
                    help="reference: one model trained on the real samples of all 4 models")
    ap.add_argument("--programs", type=int, default=0,
                    help="also time each teacher-side program at this N per class")
    args = ap.parse_args()
    cfg = ExperimentConfig()
    print(f"TrainConfig: {cfg.train}")

    if args.world:
        from bus_sim.world import World

        w = World(None, args.seed)
        t = time.perf_counter()
        sessions, test = _LazyWorld(w), w.features(w.test_date)
        C = w.num_classes
        print(f"world: |C| = {C}, test n = {test[1].size}, test features "
              f"{time.perf_counter() - t:.1f} s")
    else:
        sessions, test = synthetic_sessions(100, 25, 60, seed=args.seed)
        C = 100
        print(f"synthetic: |C| = {C}, test n = {test[1].size}")

    t = time.perf_counter()
    cl, X, y = model_data(sessions, 0, args.scenario, seed=args.seed, cfg=cfg)
    t_feat = time.perf_counter() - t
    t = time.perf_counter()
    train_supervised(X, y, C, seed=0, config=cfg.train)
    t_sup = time.perf_counter() - t
    print(f"baseline supervised K={cl.size} model on {y.size} samples: {t_sup:.2f} s "
          f"(features {t_feat:.1f} s)")

    if not args.skip_distill:
        rng = np.random.default_rng(0)
        n_max = 100 * 100  # C ~ 100 classes x N = 100 per class
        Xd = np.zeros((n_max, 100), np.float32)
        idx = np.argsort(rng.random((n_max, 100)), axis=1)[:, :10]
        Xd[np.arange(n_max)[:, None], idx] = 1.0 / np.arange(1, 11)
        z = 3 * rng.standard_normal((n_max, 100))
        P = np.exp(z - z.max(1, keepdims=True))
        P = (P / P.sum(1, keepdims=True)).astype(np.float32)
        t = time.perf_counter()
        distill(Xd, P, 100, seed=0, config=TrainConfig())
        t_d = time.perf_counter() - t
        print(f"distillation, largest set 100 classes x N=100 = {n_max} samples, "
              f"{TrainConfig().epochs_for(n_max)} epochs: {t_d:.2f} s "
              f"({t_d / t_sup:.1f}x the supervised baseline)")

    cache: dict = {}
    if args.programs:
        print(f"\nteacher-side query programs, N = {args.programs} per class, teacher 1:")
        for s in ("us", "rr", "entropy", "replay", "mixup", "boundary", "ccrr"):
            teacher = build_teacher(sessions, 1, args.scenario, C, seed=args.seed, strategy=s,
                                    cfg=cfg, cache=cache)
            req = ProgramRequest(s, args.programs, seed=1, student_classes=tuple(cl.tolist()))
            t = time.perf_counter()
            ps = run_program(req, teacher)
            dt = time.perf_counter() - t
            print(f"  {s:9s} {ps.n:5d} samples, {ps.queries:6d} black-box queries, "
                  f"{dt:6.2f} s = {1e3 * dt / ps.n:6.2f} ms per pseudo-sample")
    if args.joint:
        from agents.learning.ccl.features import to_rrf
        from agents.learning.mlp import evaluate

        Xt = to_rrf(np.asarray(test[0], np.float32), cfg.rr_k)
        for sc in args.scenarios or [args.scenario]:
            parts = [model_data(sessions, i, sc, seed=args.seed, cfg=cfg) for i in range(4)]
            Xj = np.concatenate([p[1] for p in parts])
            yj = np.concatenate([p[2] for p in parts])
            t = time.perf_counter()
            mj = train_supervised(Xj, yj, C, seed=0, config=cfg.train)
            a, m = evaluate(mj, Xt, np.asarray(test[1]))
            print(f"joint reference scenario {sc}: {np.unique(yj).size} classes, {yj.size} "
                  f"real samples, top1 {a:.3f} macro {m:.3f} ({time.perf_counter() - t:.1f} s)")
    summary: dict[str, list[tuple[float, float]]] = {}
    for sc, s in [(sc, s) for sc in (args.scenarios or [args.scenario]) for s in args.strategies]:
        t = time.perf_counter()
        rows = run_condition(sessions, test, C, s, args.n, sc, seed=args.seed,
                             config=cfg, cache=cache)
        total = time.perf_counter() - t
        summary.setdefault(s, []).append((rows[-1]["accuracy"], rows[-1]["macro_accuracy"]))
        print(f"\ncondition strategy={s} n={args.n} scenario={sc}: {total:.1f} s "
              f"({total / t_sup:.1f}x baseline; stage-0 models cached after the first)")
        print(f"{'stage':>5} {'top1':>6} {'macro':>6} {'sent':>5} {'bytes':>7} {'B/smp':>6} "
              f"{'self':>5} {'known':>5} {'s':>5}")
        for r in rows:
            per = r["bytes"] / r["pseudo_samples"] if r["pseudo_samples"] else 0
            print(f"{r['stage']:5d} {r['accuracy']:6.3f} {r['macro_accuracy']:6.3f} "
                  f"{r['pseudo_samples']:5d} {r['bytes']:7d} {per:6.0f} {r['self_samples']:5d} "
                  f"{r['known_classes']:5d} {r['seconds']:5.1f}")
    print(f"\nafter the last teacher, mean over scenarios {args.scenarios or [args.scenario]}:")
    for s, v in summary.items():
        a = np.array(v)
        print(f"  {s:9s} top1 {a[:, 0].mean():.3f}  macro {a[:, 1].mean():.3f}  "
              f"(per scenario top1: {' '.join(f'{x:.3f}' for x in a[:, 0])})")


if __name__ == "__main__":
    main()
