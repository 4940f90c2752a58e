"""A living fleet in one process (the in-process bus), and the trajectories' own answer to
"who is in range of whom when" — for the living-fleet tests."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import torch

from agents.config import LearningConfig, RobotConfig
from agents.peer import PeerRobot
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.motion import Track, offset_s
from bus_sim.world import World, WorldConfig
from fleet.modes.living.clock import Clock
from fleet.modes.living.plan import peer_params, planned_peers
from fleet.scenario.living import LivingConfig
from protocol import keys
from protocol import messages as m
from protocol.live import CLOCK_ROBOT
from recordings.ledger import Ledger

RUN = "live-test"
WORLD = WorldConfig()


def configs(f: LivingConfig, out: Path | None, *, seed: int = 0,
            hidden: int = 32) -> list[RobotConfig]:
    dates = World(WORLD, seed=seed).training_dates
    return [RobotConfig(run=RUN, robot=p.robot, role="peer", index=p.index, hub="in-process",
                        out_dir=str(out) if out else "", seed=seed, session=p.session,
                        world=WORLD.model_dump(mode="json"),
                        learning=LearningConfig(hidden=hidden), params=peer_params(f, p))
            for p in planned_peers(f, dates)]


def run_inprocess(f: LivingConfig, out: Path | None, *, seed: int = 0, hidden: int = 32):
    """Every robot on its own thread, the clock on this one; returns (clock, robots)."""
    torch.set_num_threads(1)
    net = InboxNetwork()
    clock_bus = InboxBus(RUN, CLOCK_ROBOT, Ledger(CLOCK_ROBOT, RUN, out), network=net)
    robots, threads = [], []
    cfgs = configs(f, out, seed=seed, hidden=hidden)
    alive: set[str] = set()
    clock_bus.watch_alive(lambda r, up: (alive.add if up else alive.discard)(r))
    for cfg in cfgs:
        bus = InboxBus(RUN, cfg.robot, Ledger(cfg.robot, RUN, out), network=net)
        robot = PeerRobot(cfg, bus)
        robots.append(robot)
        threads.append(threading.Thread(target=robot.run, name=cfg.robot, daemon=True))
        threads[-1].start()
    deadline = time.monotonic() + 300
    while len(alive) < len(cfgs) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert len(alive) == len(cfgs), f"not alive: {sorted({c.robot for c in cfgs} - alive)}"
    clock = Clock(clock_bus, f, [c.robot for c in cfgs], timeout_s=120)
    try:
        clock.run()
    finally:
        clock_bus.stage = f.ticks
        for cfg in cfgs:
            clock_bus.request(cfg.robot, keys.CONTROL, m.Shutdown(reason="done"), timeout=60)
        for t in threads:
            t.join(60)
        for r in robots:
            r.bus.close()
        clock_bus.close()
    return clock, robots


def expected_encounters(f: LivingConfig, cfgs: list[RobotConfig],
                        seed: int = 0) -> set[tuple[str, str, int, int]]:
    """(a, b, start tick, end tick) of every time two robots' trajectories put them within
    range: from the first tick in range to the first tick out of range (or the last tick)."""
    world = World(WORLD, seed=seed)
    tracks = {}
    for c in cfgs:
        base = Track.of_session(world.session(c.session))
        off = offset_s(base.duration, c.params["replica"], c.params["replicas"])
        tracks[c.robot] = Track.of_session(world.session(c.session), off)
    poses = {r: [tr.pose(t * f.tick_s) for t in range(f.ticks)] for r, tr in tracks.items()}
    ids = sorted(tracks)
    out = set()
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            start = None
            for t in range(f.ticks):
                pa, pb = poses[a][t], poses[b][t]
                near = math.hypot(pa.x - pb.x, pa.y - pb.y) <= f.range_m
                if near and start is None:
                    start = t
                elif not near and start is not None:
                    out.add((a, b, start, t))
                    start = None
            if start is not None:
                out.add((a, b, start, f.ticks - 1))
    return out


LIVE_TEXT = """
name = "{name}"
seed = 0
mode = "living"

[living]
robots = 6
range_m = 50
tick_s = 5
duration_s = {duration}
policy = "gossip"
strategy = "rr"
n = 2
zygote = {zygote}
{events}

[learning]
hidden = 32

[timeouts]
ready_s = 300
query_s = 30
stage_s = 120
shutdown_s = 5
"""


def live_scenario(tmp_path: Path, name: str, *, duration: float = 200, zygote: str = "true",
                  events: str = "") -> Path:
    """A six-robot gossip fleet's scenario file (the e2e and join tests'); `events` is TOML."""
    p = tmp_path / f"{name}.toml"
    p.write_text(LIVE_TEXT.format(name=name, duration=duration, zygote=zygote, events=events))
    return p
