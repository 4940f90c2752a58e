"""Eight students query one teacher at once: pseudo-samples served per second vs raw zenoh.

    python -m benchmarks.bench_throughput [--students 8] [--seconds 5] [--rounds 2]
        [--n 10] [--strategy rr] [--hidden 512]

Processes: the hub (this process, router mode); one teacher process holding two real
`agents.teacher.Teacher` robots trained alike (teacher1 logs every reply to MCAP as in a
fleet, teacher2 counts in its ledger but writes no MCAP) and a raw zenoh queryable; and
`--students` student processes, each with its own ZenohBus session and its own raw zenoh
session. In every phase all students start at the same instant and query in a closed loop
for `--seconds`: real program queries (`program.query`, strategy `--strategy`, N = `--n` per
class, a new seed each query) to teacher1 or teacher2, or raw zenoh gets carrying the same
request and reply sizes (measured from the agent phase) to the raw queryable. Phases
alternate (raw, MCAP on, MCAP off) for `--rounds` rounds, so load changes hit all three.

Reported: pseudo-samples per second served (and queries per second) against raw zenoh's
query rate times the same pseudo-samples per reply; the teacher's time inside its handler
(it answers one query at a time on its robot thread, so 1 / handler time bounds its rate)
and inside the MCAP writer, measured in the teacher process.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from typing import Any

import zenoh

from benchmarks.common import (
    RawServer,
    Row,
    configure_raw,
    first_reply,
    load,
    mean_sizes,
    median,
    p90,
    python,
    raw_get,
)
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config
from protocol import keys
from protocol.ccl import ProgramQuery, PseudoReply
from recordings.ledger import Ledger

RUN = "tput"
RAW_KEY = "bench/raw/program"
TEACHERS = {"mcap_on": "teacher1", "mcap_off": "teacher2"}


# ------------------------------------------------------------------------------ teacher process
def teacher_main(hub: str, hidden: int, out_dir: str) -> None:
    """Two real teachers (MCAP on / off) and a raw queryable, until stdin closes."""
    import torch

    from agents.config import LearningConfig, RobotConfig
    from agents.teacher import TeacherRobot as Teacher
    from agents.teacher_endpoints import TeacherEndpoints
    from recordings.mcap_io import McapLog

    torch.set_num_threads(1)
    spent = {"writer_s": 0.0, "writer_calls": 0}
    write = McapLog.write

    def timed_write(self: McapLog, *a: Any, **k: Any) -> None:
        t0 = time.perf_counter()
        write(self, *a, **k)
        spent["writer_s"] += time.perf_counter() - t0
        spent["writer_calls"] += 1

    McapLog.write = timed_write  # type: ignore[method-assign]
    handler = {"teacher1": [0.0, 0], "teacher2": [0.0, 0]}
    program = TeacherEndpoints.program

    def timed_program(self: TeacherEndpoints, env: Any, body: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return program(self, env, body)
        finally:
            h = handler[env.dst]  # the teacher the query is for
            h[0] += time.perf_counter() - t0
            h[1] += 1

    TeacherEndpoints.program = timed_program  # type: ignore[method-assign]

    robots = []
    for robot, log in (("teacher1", out_dir), ("teacher2", None)):
        cfg = RobotConfig(run=RUN, robot=robot, role="teacher", index=1, hub=hub,
                          out_dir=out_dir, seed=0, session="2012-02-12",
                          learning=LearningConfig(hidden=hidden))
        robots.append(Teacher(cfg, ZenohBus(RUN, robot, Ledger(robot, RUN, log), hub=hub)))
    with zenoh.open(robot_config(hub)) as raw:
        ents = RawServer().declare(raw, RAW_KEY)
        threads = [threading.Thread(target=t.run, daemon=True) for t in robots]
        for th in threads:
            th.start()
        print("started", flush=True)
        sys.stdin.read()  # the benchmark closes stdin when it is done
        for t in robots:
            t._stop = True
        for th in threads:
            th.join(30)
        for t in robots:
            t.bus.close()
        for e in ents:
            e.undeclare()
    print(json.dumps({"writer_s": spent["writer_s"], "writer_calls": spent["writer_calls"],
                      "handler": handler}), flush=True)


# ------------------------------------------------------------------------------ student process
def program_query(n: int, strategy: str, seed: int) -> ProgramQuery:
    # The fields of agents.learning.ccl.base.ProgramRequest.to_dict (built here without
    # importing the learning code, so that a student process stays small).
    request = {"strategy": strategy, "n": n, "k": 10, "oversample": 4, "seed": seed, "r": 1,
               "base": "rr", "max_rounds": 8, "student_classes": [], "mix": 0.5}
    return ProgramQuery(request=request, x_dense="f16", p_enc="f16", p_k=10)


def student_main(hub: str, index: int, n: int, strategy: str) -> None:
    """Run the phases the benchmark sends on stdin; answer each with one JSON line."""
    robot = f"student{index}"
    with tempfile.TemporaryDirectory() as tmp, zenoh.open(robot_config(hub)) as raw:
        bus = ZenohBus(RUN, robot, Ledger(robot, RUN, tmp), hub=hub)
        nolog = ZenohBus(RUN, f"{robot}x", Ledger(f"{robot}x", RUN, None), hub=hub)
        seed = index * 1_000_000
        print("ready", flush=True)
        for line in sys.stdin:
            cmd = json.loads(line)
            if cmd["phase"] == "sizes":
                req, rep = mean_sizes(bus.ledger)
                print(json.dumps({"request": req, "reply": rep}), flush=True)
                continue
            request = b"\x01" * int(cmd.get("request_bytes", 0))
            lat: list[float] = []
            samples = errors = 0
            while time.monotonic() < cmd["start"]:
                time.sleep(0.0005)
            end = cmd["start"] + cmd["seconds"]
            while True:
                t0 = time.monotonic()
                if t0 >= end:
                    break
                if cmd["phase"] == "raw":
                    got = first_reply(raw_get(raw, RAW_KEY, request, timeout=30))
                    ok = len(got) == 1 and len(got[0]) == cmd["reply_bytes"]
                    got_samples = cmd["samples_per_reply"] if ok else 0
                else:
                    seed += 1
                    b = bus if cmd["phase"] == "mcap_on" else nolog
                    try:
                        _, rep = b.request(TEACHERS[cmd["phase"]], keys.PROGRAM,
                                           program_query(n, strategy, seed), timeout=60,
                                           accept={"program.pseudo"})
                        assert isinstance(rep, PseudoReply)
                        got_samples, ok = rep.pseudo.khot.n + rep.pseudo.dense.n, True
                    except Exception:  # noqa: BLE001 - counted; the benchmark fails on any
                        got_samples, ok = 0, False
                t1 = time.monotonic()
                if t1 > end:
                    break  # finished after the window: not counted, on either side
                lat.append(t1 - t0)
                samples += got_samples
                errors += not ok
            print(json.dumps({"queries": len(lat), "samples": samples, "errors": errors,
                              "latencies": lat}), flush=True)
        nolog.close()
        bus.close()


# ------------------------------------------------------------------------------------ benchmark
class Fleet:
    """The teacher and student processes of one benchmark run."""

    def __init__(self, hub: str, students: int, n: int, strategy: str, hidden: int,
                 out_dir: str) -> None:
        me = ["-m", "benchmarks.bench_throughput"]
        self.teacher = python([*me, "--role", "teacher", "--hub", hub, "--hidden", str(hidden),
                               "--out", out_dir], stdin=-1, stdout=-1)
        self.students = [python([*me, "--role", "student", "--hub", hub, "--index", str(i),
                                 "--n", str(n), "--strategy", strategy], stdin=-1, stdout=-1)
                         for i in range(students)]
        for p in [self.teacher, *self.students]:
            line = p.stdout.readline().strip()  # type: ignore[union-attr]
            if line not in ("started", "ready"):
                raise RuntimeError(f"a benchmark process did not start: {line!r}")

    def ask(self, cmd: dict[str, Any]) -> list[dict[str, Any]]:
        for p in self.students:
            p.stdin.write(json.dumps(cmd) + "\n")  # type: ignore[union-attr]
            p.stdin.flush()  # type: ignore[union-attr]
        return [json.loads(p.stdout.readline()) for p in self.students]  # type: ignore[union-attr]

    def close(self) -> dict[str, Any]:
        for p in self.students:
            p.stdin.close()  # type: ignore[union-attr]
            p.wait(60)
        out, _ = self.teacher.communicate("", timeout=120)
        return json.loads(out.strip().splitlines()[-1])


def wait_alive(hub: str, robots: set[str], timeout: float) -> None:
    """Block until every robot's liveliness token is up (the teachers train first)."""
    seen: set[str] = set()
    got = threading.Event()
    bus = ZenohBus(RUN, "watcher", Ledger("watcher", RUN, None), hub=hub)

    def on_change(robot: str, alive: bool) -> None:
        if alive:
            seen.add(robot)
        if robots <= seen:
            got.set()

    try:
        bus.watch_alive(on_change)
        if not got.wait(timeout):
            raise RuntimeError(f"teachers not alive after {timeout:g} s: {robots - seen}")
    finally:
        bus.close()


def measure(students: int = 8, seconds: float = 5.0, rounds: int = 2, n: int = 10,
            strategy: str = "rr", hidden: int = 512) -> dict[str, Any]:
    port = free_port()
    hub = endpoint(port)
    with zenoh.open(hub_config(port)), tempfile.TemporaryDirectory() as tmp:
        fleet = Fleet(hub, students, n, strategy, hidden, tmp)
        try:
            wait_alive(hub, set(TEACHERS.values()), 300)
            # Warm-up (uncounted): both teachers answer, and the sizes of the exchange.
            for phase in ("mcap_on", "mcap_off"):
                fleet.ask({"phase": phase, "start": time.monotonic() + 0.2, "seconds": 1.0})
            sizes = fleet.ask({"phase": "sizes"})
            req = round(median([s["request"] for s in sizes]))
            rep = round(median([s["reply"] for s in sizes]))
            with zenoh.open(robot_config(hub)) as raw:
                configure_raw(raw, rep)
            per_reply = n * 10  # K = 10 teacher classes x N per class
            phases: dict[str, list[dict[str, Any]]] = {"raw": [], "mcap_on": [], "mcap_off": []}
            for _ in range(rounds):
                for phase in phases:
                    res = fleet.ask({"phase": phase, "start": time.monotonic() + 0.3,
                                     "seconds": seconds, "request_bytes": req,
                                     "reply_bytes": rep, "samples_per_reply": per_reply})
                    phases[phase].append({"seconds": seconds, "students": res})
        finally:
            teacher = fleet.close()
    return {"phases": phases, "teacher": teacher, "request_bytes": req, "reply_bytes": rep,
            "samples_per_reply": per_reply, "students": students, "n": n,
            "strategy": strategy, "hidden": hidden}


def summarise(res: dict[str, Any]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for phase, runs in res["phases"].items():
        secs = sum(r["seconds"] for r in runs)
        students = [s for r in runs for s in r["students"]]
        lat = [x for s in students for x in s["latencies"]]
        errors = sum(s["errors"] for s in students)
        if errors:
            raise RuntimeError(f"{errors} failed queries in phase {phase}")
        out[phase] = {"queries_per_s": sum(s["queries"] for s in students) / secs,
                      "samples_per_s": sum(s["samples"] for s in students) / secs,
                      "median_ms": median(lat) * 1e3, "p90_ms": p90(lat) * 1e3,
                      "per_round_samples_per_s": [sum(s["samples"] for s in r["students"])
                                                  / r["seconds"] for r in runs]}
    return out


def rows(res: dict[str, Any]) -> list[Row]:
    s = summarise(res)
    raw = s["raw"]["samples_per_s"]
    return [Row("throughput", f"pseudo-samples/s, {res['students']} students, MCAP on",
                s["mcap_on"]["samples_per_s"], raw, "/s", "raw zenoh, same sizes"),
            Row("throughput", f"pseudo-samples/s, {res['students']} students, MCAP off",
                s["mcap_off"]["samples_per_s"], raw, "/s", "raw zenoh, same sizes"),
            Row("throughput", "MCAP on vs off (pseudo-samples/s)",
                s["mcap_on"]["samples_per_s"], s["mcap_off"]["samples_per_s"], "/s",
                "MCAP off, same run")]


def report(res: dict[str, Any], before: str) -> None:
    s = summarise(res)
    t = res["teacher"]
    total_s = sum(r["seconds"] for r in res["phases"]["mcap_on"])
    h1, h2 = t["handler"]["teacher1"], t["handler"]["teacher2"]
    print(f"load average before: {before}   after: {load()}")
    print(f"{res['students']} students, one teacher; program {res['strategy']!r}, N = {res['n']} "
          f"per class x 10 classes = {res['samples_per_reply']} pseudo-samples a reply; "
          f"request {res['request_bytes']} B, reply {res['reply_bytes']} B; teacher MLP "
          f"hidden {res['hidden']}; {len(res['phases']['raw'])} rounds x "
          f"{res['phases']['raw'][0]['seconds']:g} s per phase")
    for phase, label in (("raw", "raw zenoh get (same sizes)"),
                         ("mcap_on", "agent, teacher logs MCAP"),
                         ("mcap_off", "agent, no MCAP")):
        p = s[phase]
        rounds = ", ".join(f"{x:,.0f}" for x in p["per_round_samples_per_s"])
        print(f"{label:28s}: {p['queries_per_s']:9.1f} queries/s  "
              f"{p['samples_per_s']:11,.0f} pseudo-samples/s  (rounds: {rounds})  "
              f"latency median {p['median_ms']:.2f} ms p90 {p['p90_ms']:.2f} ms")
    raw = s["raw"]["samples_per_s"]
    print(f"ratio agent/raw (pseudo-samples/s, MCAP on): {s['mcap_on']['samples_per_s'] / raw:.3f}")
    print(f"ratio MCAP on/off (pseudo-samples/s): "
          f"{s['mcap_on']['samples_per_s'] / s['mcap_off']['samples_per_s']:.3f}")
    # Timers cover the warm-up second too; the rates below use the same calls' totals.
    if h1[1]:
        print(f"teacher1 handler: {h1[1]} programs, {h1[0] / h1[1] * 1e3:.2f} ms each -> at most "
              f"{h1[1] / h1[0]:.0f} queries/s = {h1[1] / h1[0] * res['samples_per_reply']:,.0f} "
              f"pseudo-samples/s one at a time; busy {h1[0] / (total_s + 1.0):.0%} of its "
              f"phases' wall time")
    if h2[1]:
        print(f"teacher2 handler: {h2[1]} programs, {h2[0] / h2[1] * 1e3:.2f} ms each")
    if t["writer_calls"]:
        print(f"teacher1 MCAP writer: {t['writer_calls']} messages, "
              f"{t['writer_s'] / t['writer_calls'] * 1e6:.1f} us each, "
              f"{t['writer_s'] / max(h1[0], 1e-9):.2%} of its handler time, "
              f"{t['writer_s'] / (total_s + 1.0):.2%} of its phases' wall time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--students", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=5.0, help="per phase and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--n", type=int, default=10, help="pseudo-samples per class")
    ap.add_argument("--strategy", default="rr")
    ap.add_argument("--hidden", type=int, default=512, help="teacher MLP hidden units")
    ap.add_argument("--role", choices=("teacher", "student"), help=argparse.SUPPRESS)
    ap.add_argument("--hub", help=argparse.SUPPRESS)
    ap.add_argument("--index", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "teacher":
        teacher_main(args.hub, args.hidden, args.out)
        return
    if args.role == "student":
        student_main(args.hub, args.index, args.n, args.strategy)
        return
    before = load()
    res = measure(args.students, args.seconds, args.rounds, args.n, args.strategy, args.hidden)
    report(res, before)


if __name__ == "__main__":
    main()
