"""A tool's session on a hub (`fleet status`, `fleet down`, `fleet up --connect`): who is alive,
who they are, and asking one of them something — as a client outside the runs' books.

It speaks the wire protocol directly (protocol.envelope) with an identity of its own, e.g.
`fleet-status`; robots keep such requests apart from their runs' books (docs/protocol.md).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import zenoh

from bus_sim.zenoh_config import Credentials
from bus_sim.zenoh_mesh import client_config, open_session
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError, decode, encode
from protocol.status import StatusQuery, StatusReply

ENCODING = zenoh.Encoding("application/msgpack")
ROLE_ORDER = ("student", "dsi", "teacher", "aggregator")  # who is shut down first


@dataclass(frozen=True)
class Alive:
    """A robot with its liveliness token up, and what it said about itself (None: no answer)."""

    run: str
    robot: str
    status: StatusReply | None

    def row(self) -> dict[str, object]:
        s = self.status
        base: dict[str, object] = {"run": self.run, "id": self.robot}
        if s is None:
            return {**base, "role": None, "answered": False}
        return {**base, "role": s.role, "answered": True, "session": s.session,
                "index": s.index, "scenario": s.scenario, "seed": s.seed,
                "service": s.service, "host": s.host, "pid": s.pid, "plan": s.plan,
                "log_dir": s.log_dir, "endpoints": list(s.endpoints)}


class HubClient:
    """One client session on a hub under identity `ident`."""

    def __init__(self, endpoint: str, credentials: Credentials, *, tls_ca: str = "",
                 ident: str = "fleet-tool", timeout_ms: int = 5000) -> None:
        self.endpoint = endpoint
        self.ident = keys.check_id(ident, "client id")
        cfg = client_config(endpoint, credentials, tls_ca=tls_ca, timeout_ms=timeout_ms)
        self.session = open_session(cfg, f"cannot join the hub at {endpoint}")
        self._seq = itertools.count()

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> HubClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def alive(self, run: str | None = None, timeout: float = 3.0) -> list[tuple[str, str]]:
        """(run, robot) of every liveliness token the hub (and its mesh) knows of now."""
        pattern = keys.alive_pattern(run) if run else keys.alive_all()
        found = set()
        for reply in self.session.liveliness().get(pattern, timeout=timeout):
            if reply.ok is None:
                continue
            try:
                r, robot, _ = keys.parse(str(reply.ok.key_expr))
            except ValueError:
                continue
            found.add((r, robot))
        return sorted(found)

    def ask(self, run: str, robot: str, endpoint: str, body: m.Body,
            timeout: float) -> m.Body:
        """One request; the robot's reply body (an `error` body raises ProtocolError, no
        reply within `timeout` raises TimeoutError)."""
        payload = encode(body, run=run, src=self.ident, dst=robot, seq=next(self._seq),
                         stage=0, t=time.time_ns())
        replies = self.session.get(keys.key(run, robot, endpoint), payload=payload,
                                   encoding=ENCODING, timeout=timeout,
                                   congestion_control=zenoh.CongestionControl.BLOCK)
        for reply in replies:
            if reply.ok is None:
                continue
            _, got = decode(reply.ok.payload.to_bytes(), run=run, dst=self.ident)
            if isinstance(got, m.Error):
                raise ProtocolError(got.code, got.detail)
            return got
        raise TimeoutError(f"{robot} of run {run} did not answer within {timeout:g} s")

    def status(self, run: str, robot: str, timeout: float = 3.0) -> StatusReply | None:
        """What the robot says it is; None if it does not answer (or not with a status)."""
        try:
            reply = self.ask(run, robot, keys.STATUS, StatusQuery(), timeout)
        except (TimeoutError, ProtocolError):
            return None
        return reply if isinstance(reply, StatusReply) else None

    def robots(self, run: str | None = None) -> list[Alive]:
        """Every live robot (of `run`, or of every run) with its status."""
        return [Alive(r, robot, self.status(r, robot)) for r, robot in self.alive(run)]

    def gone(self, run: str, robot: str, timeout: float) -> bool:
        """Wait until the robot's liveliness token is gone; whether it went in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (run, robot) not in self.alive(run, timeout=1.0):
                return True
            time.sleep(0.2)
        return False


def shutdown_order(robots: list[Alive]) -> list[Alive]:
    """Students first (they are the teachers' clients), then DSI nodes, teachers and the
    aggregator; robots that did not say what they are last; by run and id within a role."""
    def rank(a: Alive) -> tuple[int, str, str]:
        role = a.status.role if a.status is not None else ""
        return (ROLE_ORDER.index(role) if role in ROLE_ORDER else len(ROLE_ORDER), a.run,
                a.robot)
    return sorted(robots, key=rank)
