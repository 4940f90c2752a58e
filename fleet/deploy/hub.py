"""The fleet's hub: a router-mode Zenoh session on loopback that admits each identity as itself
and lets it do only what its role may (bus_sim.identity)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bus_sim.identity import FleetSecret, Role, access_control, user_dictionary
from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import endpoint, free_port, hub_config
from fleet.scenario.identities import hub_identities
from protocol import keys
from recordings.ledger import Ledger

# The supervisor sends few, small messages: each in its own MCAP chunk, so that its log (the
# requests a replay re-sends) is readable up to the last message even after a SIGKILL.
SUPERVISOR_CHUNK_BYTES = 1
# What robots may query: every endpoint but control (the supervisors' alone); outsiders, the
# endpoints that only answer (not an aggregator's statistics either, which it sums).
ROBOT_QUERIES = [e for e in keys.ENDPOINTS if e != keys.CONTROL]
OUTSIDER_QUERIES = [e for e in ROBOT_QUERIES if e != keys.STATS]


def fleet_access() -> tuple[dict[str, Role], dict]:
    """The identities every hub of the fleet admits, and the access control it enforces."""
    ids = hub_identities()
    return ids, access_control(ids, ROBOT_QUERIES, OUTSIDER_QUERIES)


@dataclass
class Hub:
    bus: ZenohBus  # the supervisor's own bus identity, living in the router session
    endpoint: str
    secret: FleetSecret

    def robot_env(self, robot: str) -> dict[str, str]:
        """Environment a robot process needs to join as itself: its own credential only (the
        fleet secret never reaches a robot, and no credential goes to disk)."""
        return self.secret.credentials(robot).env()

    def alive(self) -> bool:
        """Whether this hub serves: ours always does while the run lives (it is this process);
        an external hub's client session (fleet.run.attach) asks its routers."""
        return True

    def client(self, run: str, robot: str, ledger_dir: Path) -> ZenohBus:
        """Another bus identity of the supervisor, as a client of this hub."""
        ledger = Ledger(robot, run, ledger_dir, chunk_size=SUPERVISOR_CHUNK_BYTES)
        return ZenohBus(run, robot, ledger, hub=self.endpoint,
                        credentials=self.secret.credentials(robot))


def open_hub(run: str, robot: str, ledger_dir: Path) -> Hub:
    """Open the hub on a fresh loopback port; identities' credentials derive from
    $FLEET_SECRET (or a random secret of this run's)."""
    secret = FleetSecret.from_env() or FleetSecret.random()
    port = free_port()
    ids, acl = fleet_access()
    with user_dictionary(secret, ids) as users:  # a private file that lives only while it starts
        bus = ZenohBus(run, robot, Ledger(robot, run, ledger_dir,
                                          chunk_size=SUPERVISOR_CHUNK_BYTES),
                       config=hub_config(port, dictionary_file=users, acl=acl))
    return Hub(bus, endpoint(port), secret)
