"""Where the agent stack's query round trip goes, step by step, against raw zenoh's.

    python benchmarks/profile_roundtrip.py [--n 1000] [--bytes 1024] [--no-mcap]

The topology of bench_roundtrip.py (hub here, server robot in its own process, raw and agent
queries interleaved in blocks), with timestamps (CLOCK_MONOTONIC, shared by both processes)
taken at each step of every query: the stack's functions are wrapped at run time, nothing in
the code measured is changed. Prints the median of every step over the measured queries.
The wrappers themselves cost about a microsecond a step, so the agent total here is a
little above bench_roundtrip's.
"""

from __future__ import annotations

import argparse
import json
import queue
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bus_sim.bus as bus_mod  # noqa: E402
import bus_sim.zenoh_bus as zbus_mod  # noqa: E402
from benchmarks import bench_roundtrip as br  # noqa: E402
from benchmarks.common import load, python  # noqa: E402
from bus_sim.bus import Bus  # noqa: E402
from bus_sim.zenoh_bus import ZenohBus  # noqa: E402
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config  # noqa: E402
from protocol import ccl, keys, pseudo  # noqa: E402
from protocol.envelope import decode, encode_with_kind  # noqa: E402
from recordings.ledger import Ledger  # noqa: E402

EVENTS: list[tuple[str, int]] = []
now = time.perf_counter_ns


def mark(name: str) -> None:
    EVENTS.append((name, now()))


def around(owner: Any, attr: str, before: str, after: str) -> None:
    """Wrap owner.attr so that every call is marked on entry and on return."""
    f = getattr(owner, attr)

    def wrapped(*a: Any, **k: Any) -> Any:
        mark(before)
        try:
            return f(*a, **k)
        finally:
            mark(after)

    setattr(owner, attr, wrapped)


class MarkingInbox(queue.SimpleQueue):  # type: ignore[type-arg]
    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        mark("put")
        super().put(item)


def instrument(server: bool) -> None:
    around(bus_mod.Ledger, "on_send", "rec0", "rec1")
    if server:
        around(bus_mod.Bus, "_handle", "h0", "h1")
        around(bus_mod, "decode", "dec0", "dec1")
        def respond(query: zenoh.Query, key: str, data: bytes) -> None:
            mark("resp0")  # the same calls as bus_sim.zenoh_bus._respond, marked in between
            try:
                query.reply(key, data, encoding=zbus_mod.ENCODING)
                mark("replied")
            finally:
                query.drop()
                mark("resp1")

        zbus_mod._respond = respond  # type: ignore[assignment]
        incoming = zbus_mod.IncomingQuery

        def make(*a: Any) -> Any:
            mark("cb")
            return incoming(*a)

        zbus_mod.IncomingQuery = make  # type: ignore[misc]
        return
    around(bus_mod.Bus, "request", "a0", "a1")
    start = ZenohBus._start_get

    def start_get(self: ZenohBus, *a: Any) -> Callable[[], list[bytes]]:
        mark("get0")
        collect = start(self, *a)
        mark("get1")

        def wrapped() -> list[bytes]:
            out = collect()
            mark("got")
            return out

        return wrapped

    ZenohBus._start_get = start_get  # type: ignore[method-assign]


def serve(hub: str, floats: int, mcap: bool) -> None:
    instrument(server=True)
    reply = [b""]

    def on_raw(q: zenoh.Query) -> None:
        mark("rcb0")
        q.payload.to_bytes()
        q.reply(br.RAW_KEY, reply[0], encoding=br.ENCODING)
        mark("rreplied")
        q.drop()
        mark("rcb1")

    def on_config(q: zenoh.Query) -> None:
        reply[0] = b"\x01" * int(q.payload.to_bytes())
        q.reply(br.RAW_CONFIG, b"ok")
        q.drop()

    fixed = br.cpm_reply(floats)

    def answer(env: object, body: object) -> ccl.CpmReply:
        mark("hd0")
        return fixed

    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        ents = [raw.declare_queryable(br.RAW_KEY, on_raw),
                raw.declare_queryable(br.RAW_CONFIG, on_config)]
        bus = ZenohBus(br.RUN, br.TEACHER, Ledger(br.TEACHER, br.RUN, tmp if mcap else None),
                       hub=hub)
        bus._inbox = MarkingInbox()
        bus.serve(keys.CPM, answer, {ccl.CPM_QUERY})
        print("ready", flush=True)
        while not stop.is_set():
            bus.spin_once(0.05)
        bus.close()
        for e in ents:
            e.undeclare()
    print(json.dumps(EVENTS), flush=True)


def client(hub: str, floats: int, n: int, block: int, warmup: int, mcap: bool) -> None:
    instrument(server=False)
    q = pseudo.encode_queries(np.zeros((1, floats), np.float32), num_classes=floats,
                              x_enc="f32")
    body = ccl.CpmQuery(queries=q, p_enc="f32", p_k=10)
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, tmp if mcap else None),
                       hub=hub)
        time.sleep(0.3)
        for _ in range(warmup):
            bus.request(br.TEACHER, keys.CPM, body, timeout=5)
        led = bus.ledger
        rep = round(led.received["bytes"] / led.received["messages"])
        request = b"\x01" * round(led.sent["bytes"] / led.sent["messages"])
        list(raw.get(br.RAW_CONFIG, payload=str(rep).encode(), timeout=5))

        def raw_once() -> None:
            mark("r0")
            replies = raw.get(br.RAW_KEY, payload=request, encoding=br.ENCODING, timeout=5,
                              congestion_control=br.BLOCK, consolidation=br.NO_CONSOLIDATION)
            mark("r_sent")
            br.first_reply(replies)
            mark("r1")

        for _ in range(warmup):
            raw_once()
        for i in range(max(1, n // block)):
            for side in (("raw", "agent") if i % 2 == 0 else ("agent", "raw")):
                for _ in range(block):
                    if side == "raw":
                        raw_once()
                    else:
                        bus.request(br.TEACHER, keys.CPM, body, timeout=5)
        bus.close()


def per_query(events: list[tuple[str, int]], first: str) -> list[dict[str, int]]:
    """Split a process's event list into queries, each starting at event `first`."""
    out: list[dict[str, int]] = []
    for name, t in events:
        if name == first:
            out.append({})
        if out:
            out[-1].setdefault(name, t)
    return out


def steps(client_ev: list[tuple[str, int]], server_ev: list[tuple[str, int]],
          warmup: int) -> tuple[list[tuple[str, float, bool]], list[tuple[str, float, bool]]]:
    """(label, median us, on the critical path) for the agent and the raw round trip."""
    ca = [q for q in per_query([e for e in client_ev if e[0] not in ("r0", "r_sent", "r1")],
                               "a0")][warmup:]
    # The zenoh thread (cb, put) and the robot thread (the rest) interleave: the next query's
    # callback can run before the robot thread is done with the last one, so pair by order.
    sz = per_query([e for e in server_ev if e[0] in ("cb", "put")], "cb")
    raw_names = ("rcb0", "rreplied", "rcb1")
    sh = per_query([e for e in server_ev if e[0] not in ("cb", "put", *raw_names)], "h0")
    sa = [{**z, **h} for z, h in zip(sz, sh, strict=False)][warmup:]
    cr = per_query([e for e in client_ev if e[0] in ("r0", "r_sent", "r1")], "r0")[warmup:]
    sr = per_query([e for e in server_ev if e[0] in raw_names], "rcb0")[warmup:]
    m = min(len(ca), len(sa))
    ca, sa = ca[:m], sa[:m]
    mr = min(len(cr), len(sr))
    cr, sr = cr[:mr], sr[:mr]

    def med(f: Callable[[dict[str, int], dict[str, int]], int], cs: list[dict[str, int]],
            ss: list[dict[str, int]]) -> float:
        return statistics.median(f(c, s) for c, s in zip(cs, ss, strict=True)) / 1e3

    agent = [
        ("client: envelope encode", med(lambda c, s: c["get0"] - c["a0"], ca, sa), True),
        ("client: zenoh get() call (query leaves)", med(lambda c, s: c["get1"] - c["get0"], ca,
                                                        sa), True),
        ("client: ledger + MCAP write of the request (in flight)",
         med(lambda c, s: c["rec1"] - c["rec0"], ca, sa), False),
        ("request leg: get() returned -> server callback", med(lambda c, s: s["cb"] - c["get1"],
                                                               ca, sa), True),
        ("server: zenoh callback (payload copy, enqueue)", med(lambda c, s: s["put"] - s["cb"],
                                                               ca, sa), True),
        ("server: hand-off inbox -> robot thread", med(lambda c, s: s["h0"] - s["put"], ca, sa),
         True),
        ("server: envelope + body decode, validation", med(lambda c, s: s["dec1"] - s["dec0"],
                                                           ca, sa), True),
        ("server: ledger count, dispatch", med(lambda c, s: s["hd0"] - s["dec1"] + s["dec0"]
                                               - s["h0"], ca, sa), True),
        ("server: reply envelope encode", med(lambda c, s: s["resp0"] - s["hd0"], ca, sa), True),
        ("server: zenoh reply()", med(lambda c, s: s["replied"] - s["resp0"], ca, sa), True),
        ("server: zenoh drop() (final)", med(lambda c, s: s["resp1"] - s["replied"], ca, sa),
         True),
        ("server: ledger + MCAP write of the reply (after it left)",
         med(lambda c, s: s["rec1"] - s["rec0"], ca, sa), False),
        ("reply leg: reply() returned -> client has the bytes",
         med(lambda c, s: c["got"] - s["resp1"], ca, sa), True),
        ("client: reply decode, validation, ledger count", med(lambda c, s: c["a1"] - c["got"],
                                                               ca, sa), True),
        ("total (client's request() call)", med(lambda c, s: c["a1"] - c["a0"], ca, sa), True),
    ]
    raw = [
        ("client: zenoh get() call (query leaves)", med(lambda c, s: c["r_sent"] - c["r0"], cr,
                                                        sr), True),
        ("request leg: get() returned -> server callback",
         med(lambda c, s: s["rcb0"] - c["r_sent"], cr, sr), True),
        ("server: callback: payload copy + zenoh reply()",
         med(lambda c, s: s["rreplied"] - s["rcb0"], cr, sr), True),
        ("server: callback: zenoh drop() (final)", med(lambda c, s: s["rcb1"] - s["rreplied"],
                                                       cr, sr), True),
        ("reply leg: callback returned -> client has the bytes",
         med(lambda c, s: c["r1"] - s["rcb1"], cr, sr), True),
        ("total (client's get + read)", med(lambda c, s: c["r1"] - c["r0"], cr, sr), True),
    ]
    return agent, raw


# ------------------------------------------------------------------------------ ablations
ABLATIONS = {
    "raw": "raw zenoh get (callback replies)",
    "raw+handoff": "raw, but a Python thread replies (the bus's hand-off alone)",
    "agent": "agent stack (as bench_roundtrip: teacher endpoints inline)",
    "agent, hand-off": "agent stack, queries handed to the robot's thread (inline off)",
    "agent client only": "agent client; raw server returns a prepared valid reply",
    "raw + codec": "raw get to that server, with the envelope encode/decode around it",
}
THREAD_KEY = "bench/raw/thread"


def serve_ablations(hub: str, floats: int) -> None:
    """Server of --ablations: one queryable or bus per variant, until stdin closes."""
    from functools import partial

    from protocol.envelope import encode

    fixed = br.cpm_reply(floats)
    reply = [b""]
    box: queue.SimpleQueue[zenoh.Query] = queue.SimpleQueue()

    def on_raw(q: zenoh.Query, key: str) -> None:
        q.payload.to_bytes()
        q.reply(key, reply[0], encoding=br.ENCODING)
        q.drop()

    def worker() -> None:
        while True:
            on_raw(box.get(), THREAD_KEY)

    def on_config(q: zenoh.Query) -> None:
        reply[0] = b"\x01" * int(q.payload.to_bytes())
        q.reply(br.RAW_CONFIG, b"ok")
        q.drop()

    prepared_key = keys.key(br.RUN, "teacher3", keys.CPM)
    prepared = encode(fixed, run=br.RUN, src="teacher3", dst=br.STUDENT, seq=0, stage=0, t=0)

    def on_prepared(q: zenoh.Query) -> None:
        q.payload.to_bytes()
        q.reply(prepared_key, prepared, encoding=br.ENCODING)
        q.drop()

    threading.Thread(target=worker, daemon=True).start()
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        ents = [raw.declare_queryable(br.RAW_KEY, partial(on_raw, key=br.RAW_KEY)),
                raw.declare_queryable(THREAD_KEY, box.put),
                raw.declare_queryable(br.RAW_CONFIG, on_config),
                raw.declare_queryable(prepared_key, on_prepared)]
        bus = ZenohBus(br.RUN, br.TEACHER, Ledger(br.TEACHER, br.RUN, tmp), hub=hub)
        bus.serve(keys.CPM, lambda env, body: fixed, {ccl.CPM_QUERY}, inline=True)
        handoff = ZenohBus(br.RUN, "teacher2", Ledger("teacher2", br.RUN, tmp), hub=hub)
        handoff.serve(keys.CPM, lambda env, body: fixed, {ccl.CPM_QUERY})
        threading.Thread(target=lambda: [handoff.spin_once(0.05) for _ in iter(
            stop.is_set, True)], daemon=True).start()
        print("ready", flush=True)
        while not stop.is_set():
            bus.spin_once(0.05)
        handoff.close()
        bus.close()
        for e in ents:
            e.undeclare()


def ablations(hub: str, floats: int, n: int, block: int, warmup: int) -> dict[str, list[float]]:
    q = pseudo.encode_queries(np.zeros((1, floats), np.float32), num_classes=floats,
                              x_enc="f32")
    body = ccl.CpmQuery(queries=q, p_enc="f32", p_k=10)
    out: dict[str, list[float]] = {k: [] for k in ABLATIONS}
    prepared_key = keys.key(br.RUN, "teacher3", keys.CPM)
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, tmp), hub=hub)
        time.sleep(0.3)
        for _ in range(warmup):
            bus.request(br.TEACHER, keys.CPM, body, timeout=5)
        led = bus.ledger
        rep = round(led.received["bytes"] / led.received["messages"])
        request = b"\x01" * round(led.sent["bytes"] / led.sent["messages"])
        list(raw.get(br.RAW_CONFIG, payload=str(rep).encode(), timeout=5))

        def once(side: str) -> None:
            if side in ("raw", "raw+handoff"):
                got = br.first_reply(raw.get(
                    br.RAW_KEY if side == "raw" else THREAD_KEY, payload=request,
                    encoding=br.ENCODING, timeout=5, congestion_control=br.BLOCK,
                    consolidation=br.NO_CONSOLIDATION))
                if len(got) != 1:
                    raise RuntimeError(f"{side}: no reply")
            elif side == "raw + codec":
                payload, _ = encode_with_kind(body, br.RUN, br.STUDENT, "teacher3", 0, 0,
                                              time.time_ns())
                got = br.first_reply(raw.get(
                    prepared_key, payload=payload, encoding=br.ENCODING, timeout=5,
                    congestion_control=br.BLOCK, consolidation=br.NO_CONSOLIDATION))
                decode(got[0], run=br.RUN, dst=br.STUDENT)
            else:
                robot = {"agent": br.TEACHER, "agent, hand-off": "teacher2",
                         "agent client only": "teacher3"}[side]
                bus.request(robot, keys.CPM, body, timeout=5)

        sides = list(ABLATIONS)
        for side in sides:
            for _ in range(warmup // 2):
                once(side)
        for i in range(max(1, n // block)):
            for side in sides if i % 2 == 0 else sides[::-1]:
                for _ in range(block):
                    t0 = time.perf_counter()
                    once(side)
                    out[side].append(time.perf_counter() - t0)
        bus.close()
    return out


class _Wired(Bus):
    """A Bus whose queries go straight to a peer's `_handle` on the caller's thread."""

    peer: Bus

    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        out: list[bytes] = []
        endpoint = key.rsplit("/", 1)[-1]
        self.peer._handle(bus_mod.IncomingQuery(key, endpoint, payload, out.append,
                                                lambda: None))
        return out

    def _declare_queryable(self, key: str, endpoint: str) -> None:
        pass

    def declare_alive(self) -> None:
        pass

    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        pass

    def close(self) -> None:
        self.ledger.close()


def stack_cpu(floats: int, n: int = 5000, repeats: int = 5) -> dict[str, float]:
    """CPU time of the whole stack per round trip (both ends, one thread, no network):
    best of `repeats` runs of n (thread CPU time, so that other processes on the machine
    count less), with and without the MCAP log, and the old benchmark's
    per-call reply building (pseudo.encode_cpms + the CpmReply body) alone."""
    q = pseudo.encode_queries(np.zeros((1, floats), np.float32), num_classes=floats,
                              x_enc="f32")
    body = ccl.CpmQuery(queries=q, p_enc="f32", p_k=10)
    fixed = br.cpm_reply(floats)
    out: dict[str, float] = {}
    for label, mcap in (("stack, MCAP log on", True), ("stack, MCAP log off", False)):
        with tempfile.TemporaryDirectory() as tmp:
            d = tmp if mcap else None
            a = _Wired(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, d))
            b = _Wired(br.RUN, br.TEACHER, Ledger(br.TEACHER, br.RUN, d))
            a.peer = b
            b.serve(keys.CPM, lambda env, body: fixed, {ccl.CPM_QUERY})
            best = float("inf")
            for _ in range(repeats):
                t0 = time.thread_time()
                for _ in range(n):
                    a.request(br.TEACHER, keys.CPM, body, timeout=5)
                best = min(best, (time.thread_time() - t0) / n)
            a.close()
            b.close()
            out[label] = best * 1e6
    best = float("inf")
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(n // 5):
            br.cpm_reply(floats)
        best = min(best, (time.thread_time() - t0) / (n // 5))
    out["building the CPM reply per call (old benchmark's handler)"] = best * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--bytes", type=int, default=1024)
    ap.add_argument("--block", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--no-mcap", action="store_true")
    ap.add_argument("--ablations", action="store_true",
                    help="interleave raw, raw + hand-off, agent, agent inline, agent client only")
    ap.add_argument("--serve", metavar="HUB", help=argparse.SUPPRESS)
    ap.add_argument("--serve-ablations", metavar="HUB", help=argparse.SUPPRESS)
    ap.add_argument("--floats", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.serve, args.floats, not args.no_mcap)
        return
    if args.serve_ablations:
        serve_ablations(args.serve_ablations, args.floats)
        return
    before = load()
    floats = br.n_floats(args.bytes)
    if args.ablations:
        port = free_port()
        hub = endpoint(port)
        with zenoh.open(hub_config(port)):
            proc = python([str(Path(__file__).resolve()), "--serve-ablations", hub, "--floats",
                           str(floats)], stdin=-1, stdout=-1)
            if proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
                raise RuntimeError("server did not start")
            try:
                res = ablations(hub, floats, args.n, args.block, args.warmup)
            finally:
                proc.communicate("", timeout=60)
        print(f"load average before: {before}   after: {load()}")
        base = statistics.median(res["raw"])
        print(f"{args.n} queries per variant, interleaved in blocks of {args.block}")
        for side, label in ABLATIONS.items():
            med = statistics.median(res[side])
            print(f"  {label:58s} median {med * 1e6:7.1f} us  ratio to raw {med / base:.2f}")
        return
    print("CPU per round trip, in one thread without network (best of 5 x 5000, us):")
    for label, us in stack_cpu(floats).items():
        print(f"  {label:58s} {us:8.1f}")
    port = free_port()
    hub = endpoint(port)
    with zenoh.open(hub_config(port)):
        proc = python([str(Path(__file__).resolve()), "--serve", hub, "--floats", str(floats)]
                      + (["--no-mcap"] if args.no_mcap else []), stdin=-1, stdout=-1)
        if proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
            raise RuntimeError("server did not start")
        client(hub, floats, args.n, args.block, args.warmup, not args.no_mcap)
        out, _ = proc.communicate("", timeout=60)
    server_ev = json.loads(out.strip().splitlines()[-1])
    agent, raw = steps(EVENTS, [tuple(e) for e in server_ev], args.warmup)  # type: ignore[misc]
    print(f"load average before: {before}   after: {load()}")
    print(f"medians over {args.n} queries each side (us); * = on the round trip's path")
    for title, rows in (("agent stack", agent), ("raw zenoh get", raw)):
        print(f"-- {title}")
        for label, us, path in rows:
            print(f"  {'*' if path else ' '} {label:58s} {us:8.1f}")


if __name__ == "__main__":
    main()
