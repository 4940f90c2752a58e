"""What a hub pays for poses on spatial keys: subscriber declarations against the key
expressions it holds, and a living fleet's pose traffic replayed from its real trajectories.

    python -m benchmarks.bench_pose_keys [--robots 32] [--ticks 15] [--start 30]
                                         [--schemes both:1 now:2 ...] [--offline N]
                                         [--json FILE]

Three parts, each against a baseline measured in the same run (the world is simulated):

1. Declarations: one hub (a router in its own process, as `fleet up` runs it) and 32 client
   sessions holding wildcard subscriptions on pose keys; one more session declares and
   undeclares a subscription 300 times. Hub CPU (from /proc) per declaration + undeclaration
   for subscriptions of one family (`fleet/<run>/*/pose/<cell>/*`, none intersecting another)
   against two families (`.../pose/<cell>/*` and `.../pose/*/<cell>`, where every key
   expression of one family intersects every one of the other).
2. Replay: the robots' real tracks (`scenarios/fleet<N>.toml`'s world and sessions), one real
   client session per robot with its credential against a hub with the fleet's access control;
   every tick each session moves its subscription as a robot does and puts its pose; the hub
   CPU of the moves and of the puts, per tick, and the poses delivered. Schemes: the earlier
   one (`both`: cells now and next, two key families) at 1 cell per range (the baseline), and
   agents/peer.py's (`now`: only the cells now, one family; where robots drive next comes
   with the clock's tick) at 1, 2 and 3 (`--schemes` picks others).
3. `--offline N`: from the trajectories alone (no bus), poses a robot handles per tick over a
   whole fleet<N> run for both schemes at 1-5 cells per range, against all-to-all.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from bus_sim.identity import SECRET_ENV, FleetSecret, Role, access_control, user_dictionary
from bus_sim.motion import Track, offset_s
from bus_sim.world import World, WorldConfig
from bus_sim.zenoh_config import endpoint, free_port, hub_config, robot_config
from fleet.modes.living.plan import planned_peers
from fleet.scenario.living import LivingConfig
from protocol import cells

RUN = "bench"
RANGE_M, TICK_S = 50.0, 5.0  # scenarios/fleet*.toml
Position = tuple[float, float]


def robot_id(i: int) -> str:
    return f"r{i:02d}"


def hub_main(port: int, robots: int, acl: bool) -> None:
    """The hub process: a router (with the fleet's authentication and access control if
    `acl`, from the secret in its environment) until its stdin closes."""
    ids = {robot_id(i): Role.ROBOT for i in range(robots)}
    secret = FleetSecret.from_env()
    if acl:
        if secret is None:
            raise SystemExit(f"the hub needs ${SECRET_ENV} for its access control")
        with user_dictionary(secret, ids) as users:
            s = zenoh.open(hub_config(port, users, access_control(ids, ["classes"], [])))
    else:
        s = zenoh.open(hub_config(port))
    print("ready", flush=True)
    sys.stdin.read()
    s.close()


class Hub:
    """A hub in its own process, and its CPU time."""

    def __init__(self, robots: int, acl: bool) -> None:
        self.port = free_port()
        self.secret = FleetSecret.random()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.bench_pose_keys", "--hub", str(self.port),
             str(robots), str(int(acl))], env={**os.environ, SECRET_ENV: self.secret.value},
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None and self.proc.stdout.readline().strip() == "ready"
        self.acl = acl

    def session(self, robot: str) -> zenoh.Session:
        creds = self.secret.credentials(robot) if self.acl else None
        return zenoh.open(robot_config(endpoint(self.port), creds))

    def cpu_s(self) -> float:
        f = open(f"/proc/{self.proc.pid}/stat").read().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(60)


def _quiet() -> zenoh.handlers.Callback:
    # Run on zenoh's receiving thread, as Bus.follow's subscribers do (indirect=False).
    return zenoh.handlers.Callback(lambda _s: None, indirect=False)


def _round_trip(a: zenoh.Session, b: zenoh.Session, b_robot: str) -> None:
    """Until a put of `b` (robot `b_robot`, on its own key: the access control lets it put
    nowhere else) reaches `a` through the hub: the hub has handled all that came before."""
    got: list[object] = []
    key = f"fleet/{RUN}/{b_robot}/probe"
    probe = a.declare_subscriber(key, zenoh.handlers.Callback(got.append, indirect=False))
    deadline = time.perf_counter() + 300
    while not got and time.perf_counter() < deadline:
        b.put(key, b"p")
        time.sleep(0.05)
    probe.undeclare()
    if not got:
        raise RuntimeError("no round trip through the hub in 300 s")


def declarations(holders: int = 32, each: int = 20, ops: int = 300) -> list[dict]:
    """Hub CPU per declaration + undeclaration against the subscriptions held."""
    shapes: dict[str, Callable[[int, int], str]] = {
        "one family": lambda i, j: f"fleet/{RUN}/*/pose/{i}_{j}/*",
        "two families": lambda i, j: (f"fleet/{RUN}/*/pose/{i}_{j}/*" if j % 2
                                      else f"fleet/{RUN}/*/pose/*/{i}_{j}"),
    }
    rows = []
    for name, pat in shapes.items():
        hub = Hub(holders + 1, acl=False)
        ss = [hub.session(robot_id(i)) for i in range(holders + 1)]
        held = [ss[i].declare_subscriber(pat(i, j), _quiet())
                for i in range(holders) for j in range(each)]
        _round_trip(ss[0], ss[-1], robot_id(holders))
        c0 = hub.cpu_s()
        for k in range(ops):  # half of each family, as a robot moving its subscription does
            ss[-1].declare_subscriber(pat(-1 - k, k), _quiet()).undeclare()
        _round_trip(ss[0], ss[-1], robot_id(holders))
        us = 1e6 * (hub.cpu_s() - c0) / ops
        rows.append({"shape": name, "held": holders * each, "hub_us_per_op": round(us)})
        for h in held:
            h.undeclare()
        for s in ss:
            s.close()
        hub.close()
    base = rows[0]["hub_us_per_op"] or 1
    for r in rows:
        r["x_one_family"] = round(r["hub_us_per_op"] / base, 1)
    return rows


def tracks(robots: int, ticks: int) -> dict[str, list[Position]]:
    """Every robot's position at every tick, as agents/peer.py drives (plan + Track)."""
    f = LivingConfig(robots=robots)
    world = World(WorldConfig(), seed=0)
    out = {}
    for p in planned_peers(f, world.training_dates):
        base = Track.of_session(world.session(p.session))
        tr = Track.of_session(world.session(p.session),
                              offset_s(base.duration, p.replica, p.replicas))
        out[p.robot] = [(tr.pose(t * TICK_S).x, tr.pose(t * TICK_S).y)
                        for t in range(ticks + 3)]
    return out


class Geometry:
    """Cells and reach of every robot at every tick for one grid."""

    def __init__(self, tr: dict[str, list[Position]], cpr: int) -> None:
        self.side = RANGE_M / cpr
        self.reach = {r: [cells.reach(x, y, RANGE_M, self.side) for x, y in ps]
                      for r, ps in tr.items()}
        self.cell = {r: [cells.cell_of(x, y, self.side) for x, y in ps] for r, ps in tr.items()}

    def coming(self, r: str, t: int, scheme: str) -> set[str]:
        """The key expressions robot r holds for the poses of tick t + 1 (agents/peer.py
        `_moved`: the cells now; in the earlier `both` also those that say where robots drive
        next)."""
        now = {f"fleet/{RUN}/*/pose/{cells.chunk(c)}/*" for c in self.reach[r][t + 1]}
        if scheme == "both":
            now |= {f"fleet/{RUN}/*/pose/*/{cells.chunk(c)}" for c in self.reach[r][t + 2]}
        return now | {f"fleet/{RUN}/*/pose/{cells.NEW}/*"}

    def heard(self, r: str, s: str, t: int, scheme: str) -> bool:
        """Whether r handles s's pose of tick t (the replay checks it against the hub)."""
        return self.cell[s][t] in self.reach[r][t] or scheme == "both" and \
            self.cell[s][t + 1] in self.reach[r][t + 1]


def replay(tr: dict[str, list[Position]], cpr: int, scheme: str, start: int,
           ticks: int) -> dict:
    """Move the subscriptions and put the poses of ticks start .. start + ticks - 1."""
    g = Geometry(tr, cpr)
    robots = sorted(tr)
    hub = Hub(len(robots), acl=True)
    sessions = {r: hub.session(r) for r in robots}
    got: dict[str, set[tuple[int, str]]] = {r: set() for r in robots}
    cv = threading.Condition()

    def handler(r: str) -> zenoh.handlers.Callback:
        def on(sample: zenoh.Sample) -> None:
            t, who = sample.payload.to_bytes()[:16].split(b"|")[:2]
            with cv:
                got[r].add((int(t), who.decode()))
                cv.notify_all()
        return zenoh.handlers.Callback(on, indirect=False)

    subs: dict[str, dict[str, zenoh.Subscriber]] = {r: {} for r in robots}
    ops = 0

    def follow(r: str, want: set[str]) -> None:  # Bus.follow: the new first, then the old go
        nonlocal ops
        for p in sorted(want - subs[r].keys()):
            subs[r][p] = sessions[r].declare_subscriber(p, handler(r))
            ops += 1
        for p in sorted(subs[r].keys() - want):
            subs[r].pop(p).undeclare()
            ops += 1

    for r in robots:
        follow(r, g.coming(r, start - 1, scheme))
    _round_trip(sessions[robots[0]], sessions[robots[-1]], robots[-1])
    move_s = put_s = 0.0
    delivered = late = 0
    ops0 = ops
    w0 = time.perf_counter()
    pad = b"x" * 250  # about a PoseReport's size
    for t in range(start, start + ticks):
        c0 = hub.cpu_s()
        if t > start:
            for r in robots:  # _neighbours: what only the last tick needed goes
                follow(r, g.coming(r, t - 1, scheme))
        c1 = hub.cpu_s()
        for r in robots:
            key = (f"fleet/{RUN}/{r}/pose/{cells.chunk(g.cell[r][t])}/"
                   f"{cells.chunk(g.cell[r][t + 1])}")
            sessions[r].put(key, f"{t}|{r}|".encode() + pad,
                            congestion_control=zenoh.CongestionControl.BLOCK)
        want = {r: {(t, s) for s in robots if s != r and g.heard(r, s, t, scheme)}
                for r in robots}
        delivered += sum(len(w) for w in want.values())
        deadline = time.perf_counter() + 60
        with cv:
            while not all(want[r] <= got[r] for r in robots):
                if not cv.wait(max(0.0, deadline - time.perf_counter())):
                    late += 1
                    break
        c2 = hub.cpu_s()
        for r in robots:  # _moved: subscribe to what the next tick's poses need
            follow(r, set(subs[r]) | g.coming(r, t, scheme))
        move_s += c1 - c0 + hub.cpu_s() - c2
        put_s += c2 - c1
    wall = time.perf_counter() - w0
    extra = sum(1 for r in robots for (t, s) in got[r]
                if start <= t < start + ticks and s != r and not g.heard(r, s, t, scheme))
    n = len(robots) * ticks
    row = {"scheme": scheme, "cells_per_range": cpr, "robots": len(robots), "ticks": ticks,
           "key_exprs_per_robot": round(sum(len(s) for s in subs.values()) / len(robots), 1),
           "moves_per_robot_tick": round((ops - ops0) / n, 2),
           "poses_per_robot_tick": round(delivered / n, 2), "unexpected": extra,
           "late_ticks": late, "hub_ms_per_tick_moves": round(1000 * move_s / ticks, 1),
           "hub_ms_per_tick_puts": round(1000 * put_s / ticks, 1), "wall_s": round(wall, 1)}
    for s in subs.values():
        for x in s.values():
            x.undeclare()
    for ses in sessions.values():
        ses.close()
    hub.close()
    return row


def offline(robots: int) -> list[dict]:
    """Poses a robot handles per tick over a whole run (360 ticks + the first), both schemes."""
    ticks = LivingConfig(robots=robots).ticks
    tr = tracks(robots, ticks)
    ids = sorted(tr)
    every = (robots - 1) * ticks * robots
    rows = []
    for cpr in (1, 2, 3, 4, 5):
        g = Geometry(tr, cpr)
        for scheme in ("both", "now"):
            heard = (robots - 1) * robots  # the first tick: everyone is new
            moves = 0
            for t in range(1, ticks):
                heard += sum(g.heard(r, s, t, scheme) for r in ids for s in ids if s != r)
                moves += sum(len(g.reach[r][t + 1] ^ g.reach[r][t]) * (1 + (scheme == "both"))
                             for r in ids)
            rows.append({"cells_per_range": cpr, "scheme": scheme,
                         "poses_per_robot_tick": round(heard / robots / ticks, 2),
                         "x_fewer_than_all": round(every / heard, 2),
                         "moves_per_robot_tick": round(moves / robots / ticks, 1)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=32)
    ap.add_argument("--ticks", type=int, default=15)
    ap.add_argument("--start", type=int, default=30, help="the first tick replayed (>= 1)")
    ap.add_argument("--offline", type=int, default=0, help="also count a whole fleet<N> run")
    ap.add_argument("--schemes", nargs="+", default=["both:1", "now:1", "now:2", "now:3"],
                    help="replayed scheme:cells_per_range pairs, the first the baseline")
    ap.add_argument("--json", default=None)
    ap.add_argument("--hub", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.hub:
        hub_main(int(a.hub[0]), int(a.hub[1]), a.hub[2] == "1")
        return 0
    if a.start < 1:
        ap.error("--start must be >= 1 (tick 0: every robot is new)")
    schemes = [tuple(x.split(":")) for x in a.schemes]
    if any(len(x) != 2 or x[0] not in ("both", "now") or x[1] not in "12345678"
           or len(x[1]) != 1 for x in schemes):
        ap.error(f"--schemes takes both:K or now:K with K in 1..8, not {a.schemes}")
    if a.one:  # one scheme, in a process of its own (a fresh zenoh runtime for each)
        row = replay(tracks(a.robots, a.start + a.ticks), int(a.one[1]), a.one[0], a.start,
                     a.ticks)
        print(json.dumps(row), flush=True)
        return 0
    out: dict[str, list[dict]] = {"declarations": declarations()}
    for r in out["declarations"]:
        print(json.dumps(r), flush=True)
    out["replay"] = []
    for scheme, cpr in schemes:
        done = subprocess.run(
            [sys.executable, "-m", "benchmarks.bench_pose_keys", "--one", scheme, str(cpr),
             "--robots", str(a.robots), "--ticks", str(a.ticks), "--start", str(a.start)],
            check=True, capture_output=True, text=True, timeout=1800)
        out["replay"].append(json.loads(done.stdout.strip().splitlines()[-1]))
    base = out["replay"][0]
    for r in out["replay"]:
        r["x_hub_moves"] = round(r["hub_ms_per_tick_moves"] / max(base["hub_ms_per_tick_moves"],
                                                                  0.1), 1)
        print(json.dumps(r), flush=True)
    if a.offline:
        out["offline"] = offline(a.offline)
        for r in out["offline"]:
            print(json.dumps(r), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
