"""The fleet's hub: a router-mode Zenoh session on loopback that admits only fleet members."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bus_sim.zenoh_bus import ZenohBus
from bus_sim.zenoh_config import SECRET_ENV, Credentials, endpoint, free_port, hub_config
from bus_sim.zenoh_mesh import user_dictionary
from recordings.ledger import Ledger

# The supervisor sends few, small messages: each in its own MCAP chunk, so that its log (the
# requests a replay re-sends) is readable up to the last message even after a SIGKILL.
SUPERVISOR_CHUNK_BYTES = 1


@dataclass
class Hub:
    bus: ZenohBus  # the supervisor's own bus identity, living in the router session
    endpoint: str
    credentials: Credentials

    def robot_env(self) -> dict[str, str]:
        """Environment a robot process needs to join (the credential never goes to disk)."""
        return {SECRET_ENV: self.credentials.password}

    def client(self, run: str, robot: str, ledger_dir: Path) -> ZenohBus:
        """Another bus identity of the supervisor, as a client of this hub."""
        ledger = Ledger(robot, run, ledger_dir, chunk_size=SUPERVISOR_CHUNK_BYTES)
        return ZenohBus(run, robot, ledger, hub=self.endpoint, credentials=self.credentials)


def open_hub(run: str, robot: str, ledger_dir: Path) -> Hub:
    """Open the hub on a fresh loopback port, with the fleet credential from $FLEET_SECRET
    (or a random one for this run) as its only user."""
    creds = (Credentials.from_env() or Credentials.random()).check()
    port = free_port()
    with user_dictionary(creds) as users:  # a private file that lives only while it starts
        bus = ZenohBus(run, robot, Ledger(robot, run, ledger_dir,
                                          chunk_size=SUPERVISOR_CHUNK_BYTES),
                       config=hub_config(port, creds, dictionary_file=users))
    return Hub(bus, endpoint(port), creds)
