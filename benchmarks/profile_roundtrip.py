"""Where the agent stack's query round trip goes, step by step, against raw zenoh's.

    python -m benchmarks.profile_roundtrip [--n 1000] [--bytes 1024] [--no-mcap]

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
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

import bus_sim.bus as bus_mod
import bus_sim.zenoh_bus as zbus_mod
from benchmarks import bench_roundtrip as br
from benchmarks.common import ENCODING, RawServer, first_reply, load, python, raw_get
from bus_sim.bus import IncomingQuery
from bus_sim.inbox_bus import InboxBus
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config
from protocol import ccl, keys
from protocol.envelope import decode, encode_with_kind
from recordings.ledger import Ledger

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


class MarkedRawServer(RawServer):
    """The raw server with a mark before, between and after its callback's zenoh calls."""

    def answer(self, q: zenoh.Query, key: str) -> None:
        mark("rcb0")
        q.payload.to_bytes()
        q.reply(key, self.reply, encoding=ENCODING)
        mark("rreplied")
        q.drop()
        mark("rcb1")


class MarkingInbox(queue.SimpleQueue):  # type: ignore[type-arg]
    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        mark("put")
        super().put(item)


def instrument(server: bool) -> None:
    around(bus_mod.Ledger, "on_send", "rec0", "rec1")
    if server:
        around(bus_mod.Bus, "_handle", "h0", "h1")
        around(bus_mod, "decode_as", "dec0", "dec1")  # as Bus._handle decodes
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
    """Server of the profile: bench_roundtrip's, marked, until stdin closes."""
    instrument(server=True)
    srv = MarkedRawServer()
    fixed = br.cpm_reply(floats)

    def answer(env: object, body: object) -> ccl.CpmReply:
        mark("hd0")
        return fixed

    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        ents = srv.declare(raw, br.RAW_KEY)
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
    """Raw and agent queries in blocks, every step marked."""
    instrument(server=False)
    body = br.cpm_query(floats)
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, tmp if mcap else None),
                       hub=hub)
        time.sleep(0.3)
        request, _ = br.warm_up(bus, raw, body, warmup)

        def raw_once() -> None:
            mark("r0")
            replies = raw_get(raw, br.RAW_KEY, request)
            mark("r_sent")
            first_reply(replies)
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


# (label, intervals (end mark, start mark) summed, on the round trip's path); "c." and "s."
# name the client's and the server's mark of the same query.
Step = tuple[str, list[tuple[str, str]], bool]
AGENT_STEPS: list[Step] = [
    ("client: envelope encode", [("c.get0", "c.a0")], True),
    ("client: zenoh get() call (query leaves)", [("c.get1", "c.get0")], True),
    ("client: ledger + MCAP write of the request (in flight)", [("c.rec1", "c.rec0")], False),
    ("request leg: get() returned -> server callback", [("s.cb", "c.get1")], True),
    ("server: zenoh callback (payload copy, enqueue)", [("s.put", "s.cb")], True),
    ("server: hand-off inbox -> robot thread", [("s.h0", "s.put")], True),
    ("server: envelope + body decode, validation", [("s.dec1", "s.dec0")], True),
    ("server: ledger count, dispatch", [("s.hd0", "s.dec1"), ("s.dec0", "s.h0")], True),
    ("server: reply envelope encode", [("s.resp0", "s.hd0")], True),
    ("server: zenoh reply()", [("s.replied", "s.resp0")], True),
    ("server: zenoh drop() (final)", [("s.resp1", "s.replied")], True),
    ("server: ledger + MCAP write of the reply (after it left)", [("s.rec1", "s.rec0")], False),
    ("reply leg: reply() returned -> client has the bytes", [("c.got", "s.resp1")], True),
    ("client: reply decode, validation, ledger count", [("c.a1", "c.got")], True),
    ("total (client's request() call)", [("c.a1", "c.a0")], True),
]
RAW_STEPS: list[Step] = [
    ("client: zenoh get() call (query leaves)", [("c.r_sent", "c.r0")], True),
    ("request leg: get() returned -> server callback", [("s.rcb0", "c.r_sent")], True),
    ("server: callback: payload copy + zenoh reply()", [("s.rreplied", "s.rcb0")], True),
    ("server: callback: zenoh drop() (final)", [("s.rcb1", "s.rreplied")], True),
    ("reply leg: callback returned -> client has the bytes", [("c.r1", "s.rcb1")], True),
    ("total (client's get + read)", [("c.r1", "c.r0")], True),
]


def medians(table: list[Step], cs: list[dict[str, int]], ss: list[dict[str, int]]
            ) -> list[tuple[str, float, bool]]:
    """(label, median us, on the path) of every step, query i being cs[i] and ss[i]."""
    def at(mark: str, c: dict[str, int], s: dict[str, int]) -> int:
        return (c if mark.startswith("c.") else s)[mark[2:]]

    return [(label, statistics.median(sum(at(e, c, s) - at(b, c, s) for e, b in spans)
                                      for c, s in zip(cs, ss, strict=True)) / 1e3, path)
            for label, spans, path in table]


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

    return medians(AGENT_STEPS, ca, sa), medians(RAW_STEPS, cr, sr)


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
    from protocol.envelope import encode

    fixed = br.cpm_reply(floats)
    srv = RawServer()
    box: queue.SimpleQueue[zenoh.Query] = queue.SimpleQueue()

    def worker() -> None:
        while True:
            srv.answer(box.get(), THREAD_KEY)

    prepared_key = keys.key(br.RUN, "teacher3", keys.CPM)
    prepared = encode(fixed, run=br.RUN, src="teacher3", dst=br.STUDENT, seq=0, stage=0, t=0)

    def on_prepared(q: zenoh.Query) -> None:
        q.payload.to_bytes()
        q.reply(prepared_key, prepared, encoding=ENCODING)
        q.drop()

    threading.Thread(target=worker, daemon=True).start()
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        ents = srv.declare(raw, br.RAW_KEY) + [raw.declare_queryable(THREAD_KEY, box.put),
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
    """Seconds per round trip of every variant of ABLATIONS, interleaved in blocks."""
    body = br.cpm_query(floats)
    out: dict[str, list[float]] = {k: [] for k in ABLATIONS}
    prepared_key = keys.key(br.RUN, "teacher3", keys.CPM)
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, tmp), hub=hub)
        time.sleep(0.3)
        request, _ = br.warm_up(bus, raw, body, warmup)

        def once(side: str) -> None:
            if side in ("raw", "raw+handoff"):
                got = first_reply(raw_get(raw, br.RAW_KEY if side == "raw" else THREAD_KEY,
                                          request))
                if len(got) != 1:
                    raise RuntimeError(f"{side}: no reply")
            elif side == "raw + codec":
                payload, _ = encode_with_kind(body, br.RUN, br.STUDENT, "teacher3", 0, 0,
                                              time.time_ns())
                got = first_reply(raw_get(raw, prepared_key, payload))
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


class _Wired(InboxBus):
    """A bus whose queries the peer handles on the caller's thread (no inbox, no hand-off)."""

    peer: InboxBus

    def _get(self, key: str, payload: bytes, timeout: float) -> list[bytes]:
        out: list[bytes] = []
        self.peer._handle(IncomingQuery(key, key.rsplit("/", 1)[-1], payload, out.append,
                                        lambda: None))
        return out


def stack_cpu(floats: int, n: int = 5000, repeats: int = 5) -> dict[str, float]:
    """CPU time of the whole stack per round trip (both ends, one thread, no network):
    best of `repeats` runs of n (thread CPU time, so that other processes on the machine
    count less), with and without the MCAP log, and the old benchmark's
    per-call reply building (pseudo.encode_cpms + the CpmReply body) alone."""
    body = br.cpm_query(floats)
    fixed = br.cpm_reply(floats)
    out: dict[str, float] = {}
    for label, mcap in (("stack, MCAP log on", True), ("stack, MCAP log off", False)):
        with tempfile.TemporaryDirectory() as tmp:
            d = tmp if mcap else None
            a = _Wired(br.RUN, br.STUDENT, Ledger(br.STUDENT, br.RUN, d))
            b = InboxBus(br.RUN, br.TEACHER, Ledger(br.TEACHER, br.RUN, d))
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


def server(hub: str, role: str, floats: int, extra: list[str] | None = None
           ) -> subprocess.Popen[str]:
    """This benchmark's server process (`role`: --serve or --serve-ablations), once ready."""
    proc = python(["-m", "benchmarks.profile_roundtrip", role, hub, "--floats", str(floats),
                   *(extra or [])], stdin=-1, stdout=-1)
    if proc.stdout.readline().strip() != "ready":  # type: ignore[union-attr]
        raise RuntimeError("server did not start")
    return proc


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
            proc = server(hub, "--serve-ablations", floats)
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
        proc = server(hub, "--serve", floats, ["--no-mcap"] if args.no_mcap else [])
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
