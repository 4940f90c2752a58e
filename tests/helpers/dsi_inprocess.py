"""A DSI fleet in one process on the in-process bus: the real DsiNodeRobot and AggregatorRobot,
each on its own thread, driven as fleet/modes/dsi/drive.py drives them (for fast tests)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agents.config import RobotConfig
from agents.dsi_config import DsiConfig
from agents.learning.analytic.fleet_data import Reference, reference, rel_diff
from agents.robot import Robot
from agents.run import role_class
from bus_sim.inbox_bus import InboxBus, InboxNetwork
from bus_sim.world import World, WorldConfig
from fleet.scenario.ids import AGGREGATOR, node_ids
from protocol import dsi, keys
from protocol import messages as m
from recordings.ledger import Ledger

RUN = "dsi-inproc"


@dataclass
class Fleet:
    dsi: DsiConfig
    world_cfg: WorldConfig
    out: Path
    net: InboxNetwork = field(default_factory=InboxNetwork)
    robots: dict[str, Robot] = field(default_factory=dict)
    threads: dict[str, threading.Thread] = field(default_factory=dict)
    reports: list[dsi.DsiSessionReport] = field(default_factory=list)
    last_seq: dict[str, int] = field(default_factory=dict)
    alive: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.sup = InboxBus(RUN, "supervisor", Ledger("supervisor", RUN, None), network=self.net)
        self.sup.watch_alive(lambda r, up: (self.alive.add if up else self.alive.discard)(r))
        self.nodes = node_ids(self.dsi.nodes)
        self.agg = AGGREGATOR if self.dsi.topology == "star" else None

    def config(self, robot: str) -> RobotConfig:
        role = "aggregator" if robot == AGGREGATOR else "dsi"
        index = 0 if role == "aggregator" else self.nodes.index(robot) + 1
        return RobotConfig(run=RUN, robot=robot, role=role, index=index, hub="in-process",
                           out_dir=str(self.out), seed=0, session="",
                           world=self.world_cfg.model_dump(mode="json"),
                           params={"dsi": self.dsi.model_dump(mode="json"),
                                   "peers": self.nodes, "aggregator": self.agg})

    def start(self, robot: str, ledger_dir: Path | None = None) -> None:
        cfg = self.config(robot)
        bus = InboxBus(RUN, robot, Ledger(robot, RUN, ledger_dir), network=self.net)
        r = role_class(cfg.role)(cfg, bus)
        self.robots[robot] = r
        self.threads[robot] = threading.Thread(target=self._run, args=(r,), daemon=True)
        self.threads[robot].start()
        deadline = time.monotonic() + 120
        while robot not in self.alive:
            assert time.monotonic() < deadline, f"{robot} not alive"
            time.sleep(0.01)

    @staticmethod
    def _run(r: Robot) -> None:
        try:
            r.run()
        finally:
            r.bus.close()

    def kill(self, robot: str) -> None:
        """As SIGKILL does: the robot stops at once (its files stay as they are)."""
        r = self.robots.pop(robot)
        r._stop = True
        self.threads.pop(robot).join(30)

    def ask(self, robot: str, body: m.Body, endpoint: str = keys.CONTROL) -> m.Body:
        _, reply = self.sup.request(robot, endpoint, body, timeout=120)
        return reply

    def unit(self, u: int) -> dsi.DsiSessionReport:
        i, shard = self.dsi.unit(u)
        node = self.nodes[self.dsi.assignment()[u]]
        self.sup.stage = u + 1
        rep = self.ask(node, dsi.DsiSession(session=i, date=WORLDS[self.key].training_dates[i],
                                            shard=shard))
        assert isinstance(rep, dsi.DsiSessionReport)
        self.reports.append(rep)
        if rep.seq >= 0:
            self.last_seq[node] = rep.seq
        return rep

    @property
    def key(self) -> tuple:
        return (self.world_cfg.descriptor_dim,)

    def evaluate(self) -> dict[str, np.ndarray]:
        """Every node adopts W; returns each node's W (its model reply, or the aggregator's)."""
        body = dsi.DsiEvaluate(expect=dict(self.last_seq))
        evals = {n: self.ask(n, body) for n in self.nodes}
        Ws = {}
        for n in ([self.agg] if self.agg else self.nodes):
            rep = self.ask(n, dsi.ModelQuery(), keys.MODEL)
            Ws[n] = np.frombuffer(rep.W, "<f8").reshape(rep.dim, rep.classes)
        self.evals = evals
        return Ws

    def reference(self) -> Reference:
        return reference(WORLDS[self.key], self.dsi, 0, list(range(len(self.reports))))

    def worst(self, Ws: dict[str, np.ndarray]) -> float:
        W_c = self.reference().pooled.solve(self.dsi.lam)
        return max(rel_diff(W, W_c) for W in Ws.values())

    def close(self) -> None:
        for r in list(self.robots):
            self.ask(r, m.Shutdown(reason="done"))
            self.threads[r].join(30)
        self.sup.close()


WORLDS: dict[tuple, World] = {}


def fleet(tmp: Path, dim: int = 16, **dsi_kw) -> Fleet:  # noqa: ANN003
    cfg = WorldConfig(descriptor_dim=dim)
    WORLDS.setdefault((dim,), World(cfg, seed=0))
    return Fleet(DsiConfig(**dsi_kw), cfg, tmp)
