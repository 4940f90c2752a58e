"""Benchmark the world: full 27-session build, one session / one features() in a fresh process.

Run:  python -m benchmarks.bench_world [--seed 0] [--quality]
Baseline (same run): parsing + building the real campus from the bundled GPS log.
--quality also reports what the default world gives (embedding top-1 per session, a K=10 MLP
probe across sessions, 4,096-d descriptor retrieval Recall@1) -- measured, not tuned.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np

from benchmarks.common import REPO


def fresh(code: str) -> float:
    """Wall time of `python -c code` in a fresh interpreter (imports included)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
    return time.perf_counter() - t0


def quality(world) -> None:
    accs = {d: float((lambda X, y: (X.argmax(1) == y).mean())(*world.features(d)))
            for d in world.dates}
    off = [a for d, a in accs.items() if d != world.embedding_date]
    print(f"embedding top-1: own session {accs[world.embedding_date]:.3f}; other sessions "
          f"min {min(off):.3f} median {statistics.median(off):.3f} max {max(off):.3f}")
    worst = sorted(accs.items(), key=lambda kv: kv[1])[:3]
    print("  lowest:", ", ".join(f"{d} {a:.3f}" for d, a in worst))
    try:
        from sklearn.neural_network import MLPClassifier
    except ImportError:
        print("K=10 probe skipped (scikit-learn not installed)")
    else:
        Xt, yt = world.features(world.test_date)
        rng = np.random.default_rng(0)
        res = []
        for sid in (0, 6, 12, 18, 24):
            X, y = world.features(world.training_dates[sid])
            K = rng.choice(np.intersect1d(np.unique(y), np.unique(yt)), 10, replace=False)
            m, mt = np.isin(y, K), np.isin(yt, K)
            clf = MLPClassifier((128,), max_iter=300, random_state=0).fit(X[m], y[m])
            res.append((sid, float((clf.predict(Xt[mt]) == yt[mt]).mean())))
        print("K=10 MLP (trained on session id, tested on 2012-08-04, same 10 classes; chance "
              "0.10):", ", ".join(f"id {s}: {a:.3f}" for s, a in res))
    # Descriptor retrieval: queries = test session, database = session id 0; hit if the
    # nearest database frame is within 25 m.
    db_date = world.training_dates[0]
    s_db, s_q = world.session(db_date), world.session(world.test_date)
    qi = np.arange(0, len(s_q), 5)
    for b in ("netvlad", "anyloc", "mixvpr"):
        D, Q = world.descriptors(db_date, b), world.descriptors(world.test_date, b)[qi]
        nn = np.argmax(Q @ D.T, axis=1)
        dist = np.hypot(s_db.x[nn] - s_q.x[qi], s_db.y[nn] - s_q.y[qi])
        print(f"descriptor {b:8s}: Recall@1 (25 m) {float((dist <= 25).mean()):.3f} "
              f"({len(qi)} queries of {world.test_date} vs {db_date})")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quality", action="store_true")
    a = ap.parse_args()
    from bus_sim.world import World
    from bus_sim.world.campus import build_campus, bundled_gps

    t0 = time.perf_counter()
    bundled_gps.cache_clear()
    build_campus(bundled_gps(), 60.0)
    base = time.perf_counter() - t0
    t0 = time.perf_counter()
    world = World(seed=a.seed)
    ctor = time.perf_counter() - t0
    t0 = time.perf_counter()
    n = sum(len(world.session(d)) for d in world.dates)
    build = time.perf_counter() - t0
    print(f"baseline campus build (parse real GPS log + road geometry): {base:.3f} s")
    print(f"World() construction: {ctor:.3f} s ({ctor / base:.2f}x baseline)")
    print(f"all 27 sessions: {n} frames in {build:.2f} s ({build / base:.1f}x baseline; "
          f"ctor + sessions = {ctor + build:.2f} s)")
    t0 = time.perf_counter()
    _ = world.embedding_model
    emb = time.perf_counter() - t0
    t0 = time.perf_counter()
    for d in world.dates:
        world.features(d)
    feats = time.perf_counter() - t0
    print(f"embedding model training: {emb:.2f} s; features() for all 27 sessions: {feats:.2f} s")
    t0 = time.perf_counter()
    for b in ("netvlad", "anyloc", "mixvpr"):
        world.descriptors(world.test_date, b)
    print(f"4,096-d descriptors, 3 backbones x 1 session: {time.perf_counter() - t0:.2f} s")
    imp = fresh("import bus_sim.world")
    one = fresh(f"from bus_sim.world import World; World(seed={a.seed}).session('2012-05-11')")
    ft = fresh(f"from bus_sim.world import World; World(seed={a.seed}).features('2012-05-11')")
    print(f"fresh process: import {imp:.2f} s; one session {one:.2f} s; one features() incl. "
          f"embedding model {ft:.2f} s")
    if a.quality:
        quality(world)


if __name__ == "__main__":
    main()
