"""Query round trip on loopback: the agent stack (envelope, validation, ledger, MCAP) vs raw zenoh.

Both go through the same hub, the same payload size and the same number of round trips, in one
run, and the ratio is printed (the machine is shared and noisy, absolute numbers drift).

    python benchmarks/bench_roundtrip.py [--n 2000] [--bytes 1024]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import threading
import time

import numpy as np
import zenoh

from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config
from protocol import ccl, keys, pseudo
from recordings.ledger import Ledger


def raw_roundtrips(hub: str, payload: bytes, n: int) -> list[float]:
    with zenoh.open(robot_config(hub)) as server, zenoh.open(robot_config(hub)) as client:
        key = "bench/raw/echo"

        def on_query(q: zenoh.Query) -> None:
            q.reply(key, q.payload.to_bytes())
            q.drop()

        qa = server.declare_queryable(key, on_query)
        time.sleep(0.3)
        out = []
        for _ in range(n):
            t0 = time.perf_counter()
            replies = list(client.get(key, payload=payload, timeout=5))
            out.append(time.perf_counter() - t0)
            assert replies and replies[0].ok is not None
        qa.undeclare()
        return out


def bus_roundtrips(hub: str, n_floats: int, n: int, tmp: str) -> tuple[list[float], int]:
    a = ZenohBus("bench", "student0", Ledger("student0", "bench", tmp), hub=hub)
    b = ZenohBus("bench", "teacher1", Ledger("teacher1", "bench", tmp), hub=hub)
    # Echo-like: answer n CPM rows for n query rows, the Prior exchange of the fleet.
    def answer(env, body):
        n = body.queries.n
        cpms = pseudo.encode_cpms(np.full((n, n_floats), 1.0 / n_floats, np.float32),
                                  num_classes=n_floats, p_enc="f32")
        return ccl.CpmReply(classes=[0], cpms=cpms)

    b.serve(keys.CPM, answer, {ccl.CPM_QUERY})
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            b.spin_once(0.05)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    time.sleep(0.3)
    q = pseudo.encode_queries(np.zeros((1, n_floats), np.float32), num_classes=n_floats,
                              x_enc="f32")
    body = ccl.CpmQuery(queries=q, p_enc="f32")
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        a.request("teacher1", keys.CPM, body, timeout=5)
        out.append(time.perf_counter() - t0)
    size = a.ledger.summary()["sent"]["bytes"] // n
    stop.set()
    th.join()
    a.close()
    b.close()
    return out, size


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--bytes", type=int, default=1024, help="approximate payload size")
    args = ap.parse_args()
    port = free_port()
    with zenoh.open(hub_config(port)), tempfile.TemporaryDirectory() as tmp:
        hub = endpoint(port)
        # Size the agent message first, then give raw zenoh exactly the same number of bytes.
        _, size = bus_roundtrips(hub, max(1, (args.bytes - 120) // 4), 5, tmp)
        bus, size = bus_roundtrips(hub, max(1, (args.bytes - 120) // 4), args.n, tmp)
        raw = raw_roundtrips(hub, b"\0" * size, args.n)
    med_raw, med_bus = statistics.median(raw), statistics.median(bus)
    p90 = lambda xs: float(np.percentile(xs, 90))  # noqa: E731
    print(f"payload {size} B, {args.n} round trips each, loopback via the hub")
    print(f"raw zenoh get : median {med_raw * 1e6:7.1f} us  p90 {p90(raw) * 1e6:7.1f} us")
    print(f"agent stack   : median {med_bus * 1e6:7.1f} us  p90 {p90(bus) * 1e6:7.1f} us")
    print(f"ratio agent/raw (median): {med_bus / med_raw:.2f}")


if __name__ == "__main__":
    main()
