"""`fleet up --connect` names a lost hub as the cause: the supervisor's client session knows
when it has no router left, and a request then says the hub is gone (not that a robot is)."""

from __future__ import annotations

import time

import zenoh

from bus_sim.identity import FleetSecret
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import free_port, hub_config, robot_config
from fleet.run.attach import AttachedHub
from recordings.ledger import Ledger


def test_an_external_hub_that_dies_is_named(tmp_path):
    port = free_port()
    router = zenoh.open(hub_config(port))
    ep = f"tcp/127.0.0.1:{port}"
    bus = ZenohBus("r", "supervisor", Ledger("supervisor", "r", tmp_path),
                   config=robot_config(ep))
    hub = AttachedHub(bus, ep, FleetSecret("x"))
    try:
        assert hub.alive()
        router.close()
        deadline = time.monotonic() + 10
        while hub.alive() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not hub.alive()
    finally:
        bus.close()
