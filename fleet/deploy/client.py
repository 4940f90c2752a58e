"""A tool's session on a hub (`fleet status`, `fleet down`, `fleet up --connect`): who is alive,
who they are, and asking one of them something — as a client outside the runs' books.

It speaks the wire protocol directly (protocol.envelope) under an identity of its own
(`outsider` for `fleet status`, `operator` for `fleet down`); robots keep such requests apart
from their runs' books (docs/protocol.md).
"""

from __future__ import annotations

import itertools
import re
import time
from dataclasses import dataclass

import zenoh

from bus_sim.identity import Credentials
from bus_sim.zenoh_mesh import client_config, open_session
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError, decode, encode
from protocol.status import StatusQuery, StatusReply, session_dates

ENCODING = zenoh.Encoding("application/msgpack")
# Who is shut down first: students (the teachers' clients), living-fleet peers, DSI nodes
# (their aggregator's clients), teachers, aggregators; robots of no known role last.
ROLE_ORDER = ("student", "peer", "dsi", "teacher", "aggregator")
# The roles `fleet up` plans under these ids (fleet.scenario.ids, fleet.scenario.living): what a
# robot that gives no status answer most likely is (a sweep prefixes its ids with `j<j>-`).
PLANNED_IDS = ((re.compile(r"^(j\d{1,2}-)?student\d+$"), "student"),
               (re.compile(r"^(j\d{1,2}-)?teacher\d+$"), "teacher"),
               (re.compile(r"^dsi\d+$"), "dsi"), (re.compile(r"^aggregator$"), "aggregator"),
               (re.compile(r"^r\d{2,}$"), "peer"))
ALIVE_ASKS, ALIVE_RETRY_S = 3, 0.5  # an empty liveliness answer is asked again (docs/protocol.md)


def planned_role(robot: str) -> str | None:
    """The role `fleet up` gives robot id `robot`, or None for an id it never plans."""
    return next((role for pattern, role in PLANNED_IDS if pattern.match(robot)), None)


@dataclass(frozen=True)
class Alive:
    """A robot with its liveliness token up, and what it said about itself (None: no usable
    answer, `problem` says why)."""

    run: str
    robot: str
    status: StatusReply | None
    problem: str = ""
    preparing: bool = False  # its `starting` token is up: it trains, it does not serve yet

    @property
    def role(self) -> str | None:
        """Its role: what it said, else what its id says (`planned_role`), else None."""
        return self.status.role if self.status is not None else planned_role(self.robot)

    def describe(self) -> str:
        """Its role for a person: `dsi`, or `dsi by its id, no status answer`."""
        if self.status is not None:
            return self.status.role
        return f"{self.role + ' by its id' if self.role else 'role unknown'}, {self.problem}"

    def row(self) -> dict[str, object]:
        s = self.status
        base: dict[str, object] = {"run": self.run, "id": self.robot}
        if s is None:
            return {**base, "role": None, "answered": False, "problem": self.problem,
                    "preparing": self.preparing}
        return {**base, "role": s.role, "answered": True, "session": s.session,
                "sessions": session_dates(s.session), "index": s.index,
                "scenario": s.scenario, "seed": s.seed, "service": s.service, "host": s.host,
                "pid": s.pid, "plan": s.plan, "log_dir": s.log_dir,
                "endpoints": list(s.endpoints),
                "strategies": [{"name": x.name, "version": x.version} for x in s.strategies]}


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

    def alive(self, run: str | None = None, timeout: float = 3.0, asks: int = 1,
              endpoint: str = keys.ALIVE) -> list[tuple[str, str]]:
        """(run, robot) of every liveliness token the hub (and its mesh) knows of now (of the
        robots preparing to serve, with `endpoint` = STARTING); an empty answer is asked
        again, up to `asks` times in all (docs/protocol.md, Presence)."""
        pattern = keys.alive_pattern(run, endpoint) if run else keys.alive_all(endpoint)
        found: set[tuple[str, str]] = set()
        for attempt in range(asks):
            if attempt:
                time.sleep(ALIVE_RETRY_S)
            for reply in self.session.liveliness().get(pattern, timeout=timeout):
                if reply.ok is None:
                    continue
                try:
                    r, robot, _ = keys.parse(str(reply.ok.key_expr))
                except ValueError:
                    continue
                found.add((r, robot))
            if found:
                break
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
        return self.ask_status(run, robot, timeout)[0]

    def ask_status(self, run: str, robot: str,
                   timeout: float = 3.0) -> tuple[StatusReply | None, str]:
        """(its status reply, "") or (None, why not: no answer, a refusal, an answer that
        is not a valid `status.reply`)."""
        try:
            reply = self.ask(run, robot, keys.STATUS, StatusQuery(), timeout)
        except TimeoutError:
            return None, f"no status answer in {timeout:g} s"
        except ProtocolError as e:  # a refusal, or an answer that fails the schema
            return None, f"no valid status answer ({e.code}: {e.detail})"
        if not isinstance(reply, StatusReply):
            return None, f"answered {type(reply).__name__}, not a status reply"
        return reply, ""

    def robots(self, run: str | None = None) -> list[Alive]:
        """Every live robot (of `run`, or of every run) with its status, then those still
        preparing to serve (training: they answer nothing yet)."""
        serving = self.alive(run, asks=ALIVE_ASKS)
        preparing = [rr for rr in self.alive(run, timeout=1.0, endpoint=keys.STARTING)
                     if rr not in serving]
        return [Alive(r, robot, *self.ask_status(r, robot)) for r, robot in serving] + [
            Alive(r, robot, None, "training, not serving yet", preparing=True)
            for r, robot in preparing]

    def gone(self, run: str, robot: str, timeout: float) -> bool:
        """Wait until the robot's liveliness token is gone (absent from two answers in a row:
        one empty answer proves nothing); whether it went in time."""
        deadline = time.monotonic() + timeout
        absent = 0
        while time.monotonic() < deadline:
            absent = absent + 1 if (run, robot) not in self.alive(run, timeout=1.0) else 0
            if absent == 2:
                return True
            time.sleep(0.2)
        return False


def shutdown_order(robots: list[Alive]) -> list[Alive]:
    """Students first (they are the teachers' clients), then living-fleet peers, DSI nodes
    (before their aggregator: a node waits on its receipts), teachers and aggregators; by run
    and id within a role. A robot without a status answer ranks by the role its id has in
    `fleet up`'s plans (a `dsi3` before any `aggregator`); one of no known role goes last."""
    def rank(a: Alive) -> tuple[int, str, str]:
        role = a.role
        return (ROLE_ORDER.index(role) if role in ROLE_ORDER else len(ROLE_ORDER), a.run,
                a.robot)
    return sorted(robots, key=rank)
