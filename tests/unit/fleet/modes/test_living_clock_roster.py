"""The world clock's roster when a robot's token goes and comes back (a host cut off from the
clock's and healed, docs/fleet.md "Across hosts"): it leaves the roster, is said to have left
at the tick its token went, and is back in the roster from the first tick after its token
returns — in-process, on the real Clock, with robots that report every tick they are in. Each
tick lists with every robot the cell its status of the last tick announced, and `new` for a
robot that has none (the first tick, and the one it comes back at)."""

from __future__ import annotations

import threading

from bus_sim.inbox_bus import InboxBus, InboxNetwork
from fleet.modes.living.clock import Clock
from fleet.scenario.living import LivingConfig
from protocol import keys
from protocol import live as lv
from recordings.ledger import Ledger

RUN = "clock-roster"


class Reporter:
    """A robot that reports every tick whose roster holds it, while it is reachable."""

    def __init__(self, net: InboxNetwork, robot: str) -> None:
        self.bus = InboxBus(RUN, robot, Ledger(robot, RUN, None), network=net)
        self.robot, self.ticks, self.stop = robot, [], False
        self.listed: dict[int, dict[str, str]] = {}  # tick -> the tick's cells by robot
        self.bus.subscribe(keys.CLOCK, self.on_tick, {lv.TICK}, robot=lv.CLOCK_ROBOT)
        self.bus.declare_alive()
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def on_tick(self, env, tick: lv.Tick) -> None:
        if self.robot in tick.roster:
            self.ticks.append(tick.t)
            self.listed[tick.t] = dict(zip(tick.roster, tick.cells, strict=True))
            self.bus.publish(keys.REPORT, lv.StatusReport(
                t=tick.t, accuracy=0.5, macro_accuracy=0.5, classes=[0], num_classes=2,
                kt_bytes=0, sent_bytes=0, exchanges=[], encounters=[],
                next_cell=f"{tick.t + 1}_{self.robot[-1]}"))

    def loop(self) -> None:
        while not self.stop:
            self.bus.spin_once(timeout=0.05)


def test_a_robot_whose_token_goes_and_comes_back_leaves_the_roster_and_rejoins_it():
    net = InboxNetwork()
    robots = {r: Reporter(net, r) for r in ("r00", "r01", "r02")}
    f = LivingConfig(robots=3, duration_s=50, tick_s=5)  # ticks 0 .. 10
    changes: list[tuple[str, str, int]] = []
    rosters: dict[int, list[str]] = {}
    clock_bus = InboxBus(RUN, lv.CLOCK_ROBOT, Ledger(lv.CLOCK_ROBOT, RUN, None), network=net)

    def before(t: int, t_s: float) -> None:
        if t == 3:  # cut off (its host's link to ours is dead): its token goes
            net.set_alive("r02", False)
        if t == 7:  # healed: its token is back before tick 7 is published
            net.set_alive("r02", True)

    clock = Clock(clock_bus, f, sorted(robots), timeout_s=30, before=before,
                  on_roster=lambda kind, robot, t: changes.append((kind, robot, t)),
                  on_tick=lambda: rosters.__setitem__(clock.t, list(clock.roster)))
    try:
        book = clock.run()
    finally:
        for r in robots.values():
            r.stop = True
            r.thread.join(5)
            r.bus.close()
        clock_bus.close()
    assert changes == [("left", "r02", 3), ("back", "r02", 7)]
    assert [rosters[t] for t in range(f.ticks)] == [
        ["r00", "r01"] if 3 <= t < 7 else ["r00", "r01", "r02"] for t in range(f.ticks)]
    assert robots["r02"].ticks == [0, 1, 2, *range(7, f.ticks)]
    assert [p["robots"] for p in book.timeline] == [2 if 3 <= t < 7 else 3
                                                    for t in range(f.ticks)]
    # Where each said it drives next, as the next tick lists it: r02 is `new` when it is back
    # (it reported no status of tick 6), and everyone on the first tick.
    for t in range(f.ticks):
        want = {r: "new" if t == 0 or (r == "r02" and t == 7) else f"{t}_{r[-1]}"
                for r in rosters[t]}
        assert robots["r00"].listed[t] == want, t
    assert robots["r02"].listed[7] == robots["r00"].listed[7]
