"""`fleet status` and `fleet down` against a real DSI node and aggregator on an in-process hub."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from agents.config import RobotConfig
from agents.dsi_config import DsiConfig
from agents.robot import Robot
from agents.run import role_class
from bus_sim.identity import CREDENTIAL_ENV, OUTSIDER, SECRET_ENV, FleetSecret, user_dictionary
from bus_sim.world import World, WorldConfig
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config
from bus_sim.zenoh_mesh import client_config
from fleet import scenario as scenario_mod
from fleet.cli.status import down_command, status_command
from fleet.deploy.client import Alive, HubClient, planned_role, shutdown_order
from fleet.deploy.hub import fleet_access
from fleet.modes.select import planned_configs
from protocol import keys
from protocol.envelope import encode
from protocol.status import StatusReply
from recordings.ledger import Ledger

SECRET = "status-listing-secret"
RUN = "dsi-status"
WORLD = WorldConfig(descriptor_dim=16)
DSI = DsiConfig(nodes=3, sessions=25)  # dsi0 works on 9 sessions, dsi1 and dsi2 on 8


@pytest.fixture(scope="module")
def plan(tmp_path_factory: pytest.TempPathFactory) -> dict[str, RobotConfig]:
    sc = scenario_mod.Scenario(name="unit", mode="dsi", dsi=DSI, world=WORLD)
    return {c.robot: c for c in planned_configs(sc, RUN, tmp_path_factory.mktemp("plan"))}


@pytest.fixture(scope="module")
def hub() -> Iterator[str]:
    """A hub as `fleet up` opens one: every identity admitted as itself, with its rights."""
    ids, acl = fleet_access()
    port = free_port()
    with user_dictionary(FleetSecret(SECRET), ids) as users:
        router = zenoh.open(hub_config(port, dictionary_file=users, acl=acl))
    yield endpoint(port)
    router.close()


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(SECRET_ENV, SECRET)
    monkeypatch.delenv(CREDENTIAL_ENV, raising=False)


class Serving:
    """The plan's aggregator and dsi0, each the real robot class serving on its own thread."""

    def __init__(self, plan: dict[str, RobotConfig], hub: str, out: Path) -> None:
        self.robots: dict[str, Robot] = {}
        self.threads: list[threading.Thread] = []
        for rid in ("aggregator", "dsi0"):
            cfg = plan[rid].model_copy(update={"hub": hub, "out_dir": str(out)})
            creds = FleetSecret(SECRET).credentials(rid)
            bus = ZenohBus(RUN, rid, Ledger(rid, RUN, None), config=client_config(hub, creds))
            robot = role_class(cfg.role)(cfg, bus)
            robot.setup()
            robot.register()
            bus.declare_alive()
            self.robots[rid] = robot
            self.threads.append(threading.Thread(target=self._serve, args=(robot,), daemon=True))
            self.threads[-1].start()

    @staticmethod
    def _serve(robot: Robot) -> None:
        try:
            while not robot._stop:
                robot.bus.spin_once(timeout=0.05)
        finally:
            robot.bus.close()

    def stop(self) -> None:
        for r in self.robots.values():
            r._stop = True
        for t in self.threads:
            t.join(30)


@pytest.fixture
def serving(plan: dict[str, RobotConfig], hub: str, tmp_path: Path) -> Iterator[Serving]:
    s = Serving(plan, hub, tmp_path)
    with HubClient(hub, FleetSecret(SECRET).credentials(OUTSIDER), ident=OUTSIDER) as c:
        deadline = time.monotonic() + 20
        while len(c.alive(RUN)) < 2:
            assert time.monotonic() < deadline, "the robots' tokens never showed"
            time.sleep(0.05)
    yield s
    s.stop()


def _dates(plan: dict[str, RobotConfig], robot: str) -> list[str]:
    """The dates of the robot's units of work, each once, in order (the plan's own cut)."""
    dates = World(WORLD, seed=plan[robot].seed).training_dates[: DSI.sessions]
    return [dates[u] for u, k in sorted(DSI.assignment().items())
            if f"dsi{k}" == robot]


def test_status_lists_a_serving_dsi_node_with_its_role_and_sessions(
        plan, hub, serving, env, capsys):
    assert len(plan["dsi0"].session) > 64  # 9 comma-joined dates: over the old 64-char limit
    assert status_command(hub, RUN, as_json=True) == 0
    rows = {r["id"]: r for r in json.loads(capsys.readouterr().out)["robots"]}
    assert set(rows) == {"aggregator", "dsi0"}
    node, agg = rows["dsi0"], rows["aggregator"]
    assert node["answered"] and node["role"] == "dsi" and node["index"] == 1
    assert node["sessions"] == _dates(plan, "dsi0") and len(node["sessions"]) == 9
    assert node["session"] == ",".join(node["sessions"])
    assert "status" in node["endpoints"]
    assert agg["answered"] and agg["role"] == "aggregator"
    assert {"stats", "model", "status"} <= set(agg["endpoints"])
    assert agg["session"] == "" and agg["sessions"] == []

    assert status_command(hub, RUN, as_json=False) == 0
    text = capsys.readouterr().out
    (line,) = [ln for ln in text.splitlines() if " dsi0 " in ln]
    assert " dsi " in line and f"{node['sessions'][0]} +8" in line and "busy?" not in line


def test_a_node_with_a_session_cut_into_shards_names_each_date_once(plan, tmp_path):
    """With [dsi] shards = 2 a node's config names each date twice (one unit per shard); its
    status reply names it once."""
    cfg = plan["dsi0"].model_copy(update={"out_dir": str(tmp_path)})
    doubled = ",".join(d for d in cfg.session.split(",") for _ in range(2))
    robot = role_class("dsi")(cfg.model_copy(update={"session": doubled}), _NoBus())
    robot._plan = "0" * 32
    reply = robot.status(None, None)  # type: ignore[arg-type]
    assert reply.session == cfg.session and reply.role == "dsi"


class _NoBus:
    """What Robot.status asks of a bus."""

    members = None

    def served_endpoints(self) -> list[str]:
        return ["control", "status"]


def test_fleet_down_stops_the_dsi_node_before_its_aggregator(hub, serving, env, capsys):
    assert down_command(hub, RUN, timeout=30) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [f"dsi0 (dsi, run {RUN}): shut down",
                   f"aggregator (aggregator, run {RUN}): shut down"]
    assert all(r._stop for r in serving.robots.values())


def _status(robot: str, role: str) -> StatusReply:
    return StatusReply(robot=robot, run=RUN, role=role, index=0, session="", scenario=0,
                       seed=0, plan="0" * 32, service=False, host="h", pid=1, log_dir="/",
                       endpoints=[], strategies=[])


def test_shutdown_order_students_first_nodes_before_their_aggregator():
    said = [("aggregator", "aggregator"), ("teacher2", "teacher"), ("dsi1", "dsi"),
            ("student0", "student"), ("r03", "peer")]
    robots = [Alive(RUN, rid, _status(rid, role)) for rid, role in said]
    robots += [Alive(RUN, "dsi0", None, "no status answer in 3 s"),  # ranked by its id
               Alive(RUN, "mystery", None, "no status answer in 3 s"),
               Alive("other-run", "dsi0", _status("dsi0", "dsi")),
               Alive(RUN, "j2-student0", None, "no status answer in 3 s")]
    order = [(a.run, a.robot) for a in shutdown_order(robots)]
    assert order == [(RUN, "j2-student0"), (RUN, "student0"), (RUN, "r03"), (RUN, "dsi0"),
                     (RUN, "dsi1"), ("other-run", "dsi0"), (RUN, "teacher2"),
                     (RUN, "aggregator"), (RUN, "mystery")]
    assert robots[5].describe() == "dsi by its id, no status answer in 3 s"
    assert robots[6].describe() == "role unknown, no status answer in 3 s"
    assert robots[0].describe() == "aggregator"
    assert [planned_role(r) for r in ("dsi12", "j3-teacher1", "aggregator", "r007", "x1")] == \
        ["dsi", "teacher", "aggregator", "peer", None]


def test_an_answer_that_fails_the_schema_is_named_not_taken_for_busy(hub, env):
    """A robot whose status reply does not decode is listed with the decoder's reason."""
    creds = FleetSecret(SECRET).credentials("dsi4")
    s = zenoh.open(client_config(hub, creds))
    bad = _status("dsi4", "dsi")
    bad.session = "2012-01-08,,2012-01-15"  # an empty date: invalid_body on decode
    key = keys.key(RUN, "dsi4", keys.STATUS)

    def answer(q: zenoh.Query) -> None:
        q.reply(key, encode(bad, run=RUN, src="dsi4", dst=OUTSIDER, seq=0, stage=0, t=0))

    q = s.declare_queryable(key, answer)
    token = s.liveliness().declare_token(keys.key(RUN, "dsi4", keys.ALIVE))
    try:
        with HubClient(hub, FleetSecret(SECRET).credentials(OUTSIDER), ident=OUTSIDER) as c:
            deadline = time.monotonic() + 20
            while (RUN, "dsi4") not in c.alive(RUN):
                assert time.monotonic() < deadline
                time.sleep(0.05)
            (a,) = [a for a in c.robots(RUN) if a.robot == "dsi4"]
        assert a.status is None and "invalid_body" in a.problem and "session" in a.problem
        assert a.row()["problem"] == a.problem and a.role == "dsi"
    finally:
        token.undeclare()
        q.undeclare()
        s.close()
