"""Fuzz every endpoint of a real teacher and a real student with 10,000+ messages each.

    python -m benchmarks.bench_fuzz [--count 10000] [--seed 0]   (from the repo root)

Mutations: random bytes, truncation, byte flips, huge length headers, oversized payloads,
wrong protocol version, wrong run id, unknown kinds, and mutated fields (wrong types,
missing/extra fields, NaN/Inf and cut numeric blocks). Every reply must be a well-formed
envelope (a typed error for every refusal) and no refusal may change the robot's model or
knowledge (a hash of both). The baseline is the same robot answering valid classes queries.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import msgpack

from agents.fuzzing import build_robot, fuzz, seeds
from protocol import keys


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--count", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    failed = False
    for role in ("teacher", "student", "aggregator"):
        with tempfile.TemporaryDirectory() as tmp:
            robot, bus = build_robot(role, tmp)
            ep = {"teacher": keys.CLASSES, "student": keys.CONTROL,
                  "aggregator": keys.MODEL}[role]
            valid = msgpack.packb(seeds(bus.robot)[ep][0])
            t0 = time.perf_counter()
            for _ in range(200):
                bus.deliver(ep, valid)
            base = (time.perf_counter() - t0) / 200
            t0 = time.perf_counter()
            rep = fuzz(robot, bus, args.count, seed=args.seed)
            per = (time.perf_counter() - t0) / rep.sent
            errors = sum(v for k, v in rep.by_reply.items() if k.startswith("error:"))
            print(f"\n{role}: {rep.sent} messages, {errors} typed errors, "
                  f"{rep.sent - errors} valid answers, {rep.bad_replies} malformed replies, "
                  f"{rep.state_changes} state changes after a refusal")
            print(f"  per message {per * 1e6:.0f} us; valid-request baseline {base * 1e6:.0f} us;"
                  f" ratio {per / base:.2f}")
            print("  mutations: " + ", ".join(f"{k} {v}" for k, v in
                                               sorted(rep.by_mutation.items())))
            print("  replies:   " + ", ".join(f"{k} {v}" for k, v in
                                               sorted(rep.by_reply.items())))
            failed |= rep.bad_replies > 0 or rep.state_changes > 0
    if failed:
        raise SystemExit("fuzzing found a defect")


if __name__ == "__main__":
    main()
