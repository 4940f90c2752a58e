"""Query round trip on loopback: the agent stack vs raw zenoh get, interleaved in one run.

    python -m benchmarks.bench_roundtrip [--n 2000] [--bytes 1024] [--block 1] [--chunk B]
                                          [--inprocess]

Topology, the same for both sides: a router-mode hub in this process; a server process (a
robot) holding a raw zenoh queryable and a teacher's ZenohBus; this process as the client,
holding a raw zenoh session and a student's ZenohBus. Every query goes client -> hub ->
server -> hub -> client, as between two robots of a fleet. Raw and agent queries alternate
(ABBA order, one query per turn by default) after a warm-up, so load changes hit both alike:
this shared VM changes its speed within seconds (the raw median moved 280-900 us between
runs), and with blocks of 50 (`--block 50`, this benchmark's default until 2026-12-20) a
change that fell on one side's blocks moved a run's median ratio by up to 0.3 and its p90
ratio by up to 0.7 (docs/benchmarks.md, "Interleaving"). Raw zenoh carries
exactly the agent's request and reply sizes (measured from the agent's ledgers), with the
same get options the bus uses (encoding, congestion control BLOCK, no consolidation, the
first answer taken as it arrives).

The agent side is the whole stack on both ends: envelope encoding, msgpack validation of the
envelope and the typed body, the ledger's counters and its MCAP log of every message sent,
the robot's thread discipline (a teacher's endpoints are inline: handled on the zenoh thread
while the robot's thread waits, behind the lock that keeps them off its own code; `--handoff`
hands every query to the robot's thread instead). The teacher's handler returns a
reply body built once (a CPM reply of --bytes), so what is measured is the stack, not the
application's work; `--build-reply` builds the CPM body in every call instead, as the first
version of this benchmark did (its cost is in docs/benchmarks.md's profile).
`--inprocess` runs the server in a thread of this process instead (the first version's
topology: client and server then share one interpreter lock).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from benchmarks.common import (
    RawServer,
    Row,
    first_reply,
    load,
    match_raw_sizes,
    median,
    p90,
    python,
    raw_get,
)
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config
from protocol import ccl, keys, pseudo
from recordings.ledger import Ledger
from recordings.mcap_io import ROBOT_CHUNK_BYTES

RUN, STUDENT, TEACHER = "bench", "student0", "teacher1"
RAW_KEY = "bench/raw/cpm"


def n_floats(nbytes: int) -> int:
    """CPM floats of a message of about `nbytes` bytes."""
    return max(1, (nbytes - 120) // 4)


def cpm_query(floats: int) -> ccl.CpmQuery:
    """The student's CPM query of one dense sample of `floats` floats."""
    q = pseudo.encode_queries(np.zeros((1, floats), np.float32), num_classes=floats,
                              x_enc="f32")
    return ccl.CpmQuery(queries=q, p_enc="f32", p_k=10)


def cpm_reply(floats: int) -> ccl.CpmReply:
    """The teacher's CPM reply to it."""
    cpms = pseudo.encode_cpms(np.full((1, floats), 1.0 / floats, np.float32),
                              num_classes=floats, p_enc="f32")
    return ccl.CpmReply(classes=[0], cpms=cpms)


def warm_up(bus: ZenohBus, raw: zenoh.Session, body: ccl.CpmQuery,
            warmup: int) -> tuple[bytes, int]:
    """`warmup` agent queries to the teacher, then the raw server set to the agent's sizes:
    returns the raw request (as long as the agent's) and the reply size."""
    for _ in range(warmup):
        bus.request(TEACHER, keys.CPM, body, timeout=5)
    return match_raw_sizes(raw, bus.ledger)


Span = tuple[float, float]  # perf_counter: CLOCK_MONOTONIC, the same clock in every process


def time_chunk_writes(ledger: Ledger, spans: list[Span]) -> None:
    """Time this ledger's MCAP batch writes (each one finishes a chunk) into `spans`.

    For `--tail` only: the wrapper is set on this one log object at run time; the robots'
    code is not changed.
    """
    log = ledger._log
    if log is None:
        return
    write_batch = log._write_batch

    def timed() -> None:
        t0 = time.perf_counter()
        write_batch()
        spans.append((t0, time.perf_counter()))

    log._write_batch = timed  # type: ignore[method-assign]


def serve(hub: str, floats: int, build_reply: bool, log_dir: str | None,
          stop: threading.Event, ready: threading.Event, inline: bool = True,
          chunk: int = ROBOT_CHUNK_BYTES, spans: list[Span] | None = None) -> None:
    """The server robot: a raw echo-like queryable and a teacher bus, until `stop`."""
    fixed = cpm_reply(floats)

    def answer(env: object, body: object) -> ccl.CpmReply:
        return cpm_reply(floats) if build_reply else fixed

    with zenoh.open(robot_config(hub)) as raw:
        entities = RawServer().declare(raw, RAW_KEY)
        bus = ZenohBus(RUN, TEACHER, Ledger(TEACHER, RUN, log_dir, chunk_size=chunk), hub=hub)
        if spans is not None:
            time_chunk_writes(bus.ledger, spans)
        try:
            bus.serve(keys.CPM, answer, {ccl.CPM_QUERY}, inline=inline)  # as agents/teacher.py
            ready.set()
            while not stop.is_set():
                bus.spin_once(0.05)
        finally:
            bus.close()
            for e in entities:
                e.undeclare()


def server_main(hub: str, floats: int, build_reply: bool, mcap: bool, inline: bool,
                chunk: int, spans_file: str | None) -> None:
    """`--serve`: run `serve` in this process until stdin closes."""
    stop, ready = threading.Event(), threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    threading.Thread(target=lambda: (ready.wait(), print("ready", flush=True)),
                     daemon=True).start()
    with tempfile.TemporaryDirectory() as tmp:
        spans: list[Span] | None = [] if spans_file else None
        serve(hub, floats, build_reply, tmp if mcap else None, stop, ready, inline, chunk, spans)
    if spans_file:
        Path(spans_file).write_text(json.dumps(spans))


def measure(n: int, nbytes: int = 1024, block: int = 1, warmup: int = 200,
            inprocess: bool = False, build_reply: bool = False,
            mcap: bool = True, inline: bool = True,
            chunk: int = ROBOT_CHUNK_BYTES, tail: bool = False) -> dict[str, object]:
    """Interleaved raw and agent round trips; returns samples (seconds) and sizes.

    With `tail`, also the counted round trips' spans per side and both robots' MCAP batch
    writes (`trips`, `client_writes`, `server_writes`), for `tail_report`.
    """
    floats = n_floats(nbytes)
    port = free_port()
    hub = endpoint(port)
    with zenoh.open(hub_config(port)), tempfile.TemporaryDirectory() as tmp:
        stop, ready = threading.Event(), threading.Event()
        server_spans: list[Span] = []
        spans_file = str(Path(tmp) / "server_writes.json")
        server: object
        if inprocess:
            server = threading.Thread(target=serve, args=(
                hub, floats, build_reply, tmp + "/srv" if mcap else None, stop, ready, inline,
                chunk, server_spans if tail else None))
            server.start()
            if not ready.wait(30):
                raise RuntimeError("in-process server did not start")
        else:
            server = python(["-m", "benchmarks.bench_roundtrip", "--serve", hub, "--floats",
                             str(floats)] + (["--build-reply"] if build_reply else [])
                            + ([] if mcap else ["--no-mcap"])
                            + ([] if inline else ["--handoff"]) + ["--chunk", str(chunk)]
                            + (["--spans", spans_file] if tail else []),
                            stdin=-1, stdout=-1)
            line = server.stdout.readline()  # type: ignore[attr-defined]
            if line.strip() != "ready":
                raise RuntimeError(f"server process did not start: {line!r}")
        try:
            res = _client(hub, floats, n, block, warmup, tmp if mcap else None, chunk, tail)
        finally:
            if inprocess:
                stop.set()
                server.join()  # type: ignore[attr-defined]
            else:
                server.stdin.close()  # type: ignore[attr-defined]
                server.wait(30)  # type: ignore[attr-defined]
        if tail:
            res["server_writes"] = server_spans if inprocess else \
                [tuple(s) for s in json.loads(Path(spans_file).read_text())]
        return res


def _client(hub: str, floats: int, n: int, block: int, warmup: int,
            tmp: str | None, chunk: int = ROBOT_CHUNK_BYTES,
            tail: bool = False) -> dict[str, object]:
    body = cpm_query(floats)
    with zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(RUN, STUDENT, Ledger(STUDENT, RUN, tmp, chunk_size=chunk), hub=hub)
        client_spans: list[Span] = []
        trips: dict[str, list[Span]] | None = {"raw": [], "agent": []} if tail else None
        if tail:
            time_chunk_writes(bus.ledger, client_spans)
        try:
            time.sleep(0.3)  # let the hub propagate both servers' declarations

            def agent_once() -> float:
                t0 = time.perf_counter()
                bus.request(TEACHER, keys.CPM, body, timeout=5)
                return time.perf_counter() - t0

            request, rep_size = warm_up(bus, raw, body, warmup)

            def raw_once() -> float:
                t0 = time.perf_counter()
                got = first_reply(raw_get(raw, RAW_KEY, request))
                dt = time.perf_counter() - t0
                if len(got) != 1 or len(got[0]) != rep_size:
                    raise RuntimeError("raw query got no reply of the expected size")
                return dt

            for _ in range(warmup):
                raw_once()
            raw_t, agent_t = interleave(raw_once, agent_once, n, block, trips)
        finally:
            bus.close()
    return {"raw": raw_t, "agent": agent_t, "request_bytes": len(request),
            "reply_bytes": rep_size,
            "trips": trips, "client_writes": client_spans}


def tail_report(res: dict[str, object]) -> list[str]:
    """Split the agent's counted round trips by whether a robot's MCAP batch write (the one
    that finishes a chunk) overlapped them, and compare each part with raw zenoh."""
    client_w, server_w = res["client_writes"], res["server_writes"]
    trips = res["trips"]["agent"]  # type: ignore[index]  # the counted ones, as interleave kept them

    def hit(trip: Span, spans: object) -> bool:
        return any(s < trip[1] and e > trip[0] for s, e in spans)  # type: ignore[attr-defined]

    raw = np.asarray(res["raw"]) * 1e6
    agent = np.asarray(res["agent"]) * 1e6
    c = np.array([hit(t, client_w) for t in trips], bool)
    s = np.array([hit(t, server_w) for t in trips], bool)
    lines = [f"MCAP batch writes: client {len(client_w)}, server {len(server_w)} "  # type: ignore[arg-type]
             f"(each finishes a chunk); their length: client median "
             f"{np.median(_lengths(client_w)):.0f} us, "
             f"server {np.median(_lengths(server_w)):.0f} us"]
    for label, mask in (("no write", ~c & ~s), ("client's only", c & ~s),
                        ("server's only", s & ~c), ("both", c & s)):
        if mask.any():
            xs = agent[mask]
            lines.append(f"agent round trips with {label:14s}: {mask.sum():5d}  median "
                         f"{np.median(xs):7.1f} us  p90 {np.percentile(xs, 90):7.1f} us")
    clean = agent[~c & ~s]
    if clean.size:
        lines.append(f"ratio agent/raw without the write-carrying trips: median "
                     f"{np.median(clean) / np.median(raw):.2f}, p90 "
                     f"{np.percentile(clean, 90) / np.percentile(raw, 90):.2f}")
    return lines


def _lengths(spans: object) -> list[float]:
    return [(e - s) * 1e6 for s, e in spans] or [float("nan")]  # type: ignore[attr-defined]


def interleave(raw_once: Callable[[], float], agent_once: Callable[[], float], n: int,
               block: int, spans: dict[str, list[Span]] | None = None,
               ) -> tuple[list[float], list[float]]:
    """n timed round trips per side, the sides taking turns of `block` queries (ABBA); with
    `spans`, also each counted round trip's (start, start + its time) per side, for `--tail`.

    A round trip counts only when the query before it was of the same side: each side's
    server logs its reply after sending it, so that work runs while the next query travels
    and would be charged to the other side at every switch (measured: a raw query right
    after an agent query took 13-19 us more than one after a raw query, at a 340-410 us
    median; docs/benchmarks.md, "Interleaving"). With ABBA turns the first query of a turn
    follows its own side, so every other turn of one query counts.
    """
    out: dict[str, list[float]] = {"raw": [], "agent": []}
    once = {"raw": raw_once, "agent": agent_once}
    prev, turn = "", 0
    while len(out["raw"]) < n or len(out["agent"]) < n:
        for side in ("raw", "agent") if turn % 2 == 0 else ("agent", "raw"):
            for _ in range(block):
                t0 = time.perf_counter()
                dt = once[side]()
                if side == prev:
                    out[side].append(dt)
                    if spans is not None and len(spans[side]) < n:
                        spans[side].append((t0, t0 + dt))
                prev = side
        turn += 1
    return out["raw"][:n], out["agent"][:n]


def rows(res: dict[str, object]) -> list[Row]:
    raw, agent = res["raw"], res["agent"]
    return [Row("roundtrip", "median us", median(agent) * 1e6, median(raw) * 1e6, "us",  # type: ignore[arg-type]
                "raw zenoh get"),
            Row("roundtrip", "p90 us", p90(agent) * 1e6, p90(raw) * 1e6, "us",  # type: ignore[arg-type]
                "raw zenoh get")]


def report(res: dict[str, object], args: argparse.Namespace, before: str) -> None:
    raw, agent = res["raw"], res["agent"]
    print(f"load average before: {before}   after: {load()}")
    print(f"payload: request {res['request_bytes']} B, reply {res['reply_bytes']} B "
          f"(raw zenoh: the same sizes); {len(agent)} round trips each "  # type: ignore[arg-type]
          f"interleaved in turns of {args.block}, each counted after its own side; server "
          f"{'in this process' if args.inprocess else 'in its own process'}; "
          f"{'reply built per call' if args.build_reply else 'reply body built once'}; "
          f"{'no MCAP log' if args.no_mcap else f'MCAP log on both ends ({args.chunk} B chunks)'}; "
          f"{'queries handed to the robot thread' if args.handoff else 'endpoint inline'}")
    print(f"raw zenoh get : median {median(raw) * 1e6:7.1f} us  p90 {p90(raw) * 1e6:7.1f} us")  # type: ignore[arg-type]
    print(f"agent stack   : median {median(agent) * 1e6:7.1f} us  p90 {p90(agent) * 1e6:7.1f} us")  # type: ignore[arg-type]
    print(f"ratio agent/raw (median): {median(agent) / median(raw):.2f}")  # type: ignore[arg-type]
    print(f"ratio agent/raw (p90): {p90(agent) / p90(raw):.2f}")  # type: ignore[arg-type]
    # The tail and the mean too: MCAP batching moves the log's cost into the round trip that
    # completes a chunk (about 1 in 30 at 1 KB), which the median and p90 do not show.
    for label, xs in (("raw zenoh get", raw), ("agent stack", agent)):
        q = np.percentile(np.asarray(xs) * 1e6, [75, 95, 99])  # type: ignore[arg-type]
        print(f"{label:14s}: mean {np.mean(xs) * 1e6:7.1f} us  p75 {q[0]:7.1f}  "  # type: ignore[arg-type]
              f"p95 {q[1]:7.1f}  p99 {q[2]:7.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="round trips per side")
    ap.add_argument("--bytes", type=int, default=1024, help="approximate message size")
    ap.add_argument("--block", type=int, default=1,
                    help="round trips per side and turn of the interleaving")
    ap.add_argument("--inprocess", action="store_true", help="server thread in this process")
    ap.add_argument("--build-reply", action="store_true", help="build the CPM body per call")
    ap.add_argument("--no-mcap", action="store_true",
                    help="ledgers count but write no MCAP (to see what the log costs)")
    ap.add_argument("--handoff", action="store_true",
                    help="serve without inline=True (every query handed to the robot's thread)")
    ap.add_argument("--chunk", type=int, default=ROBOT_CHUNK_BYTES,
                    help="both robots' MCAP chunk size in bytes (default: the robots' own)")
    ap.add_argument("--tail", action="store_true",
                    help="also split the agent's round trips by the MCAP chunk writes they carry")
    ap.add_argument("--serve", metavar="HUB", help=argparse.SUPPRESS)
    ap.add_argument("--spans", help=argparse.SUPPRESS)
    ap.add_argument("--floats", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        server_main(args.serve, args.floats, args.build_reply, not args.no_mcap,
                    not args.handoff, args.chunk, args.spans)
        return
    before = load()
    res = measure(args.n, args.bytes, args.block, inprocess=args.inprocess,
                  build_reply=args.build_reply, mcap=not args.no_mcap,
                  inline=not args.handoff, chunk=args.chunk, tail=args.tail)
    report(res, args, before)
    if args.tail:
        print("\n".join(tail_report(res)))


if __name__ == "__main__":
    main()
