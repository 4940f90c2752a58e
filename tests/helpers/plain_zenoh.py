"""A plain zenoh client as docs/protocol.md describes it, a free loopback port and the cleanup
of the processes a test started; imports no project module, so tests that play a third party
written from the docs alone can use it."""

from __future__ import annotations

import json
import socket
import subprocess
import time

import zenoh


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def client(hub: str, credential: str) -> zenoh.Session:
    """Connect as docs/protocol.md, "Transport", says, with a credential `identity:password`
    (what `fleet credential outsider` prints)."""
    user, _, password = credential.partition(":")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps([hub]))
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(cfg)


def credential(identity: str, env: dict[str, str]) -> str:
    """`fleet credential IDENTITY`'s line, as a user who holds $FLEET_SECRET gets it."""
    out = subprocess.run(["fleet", "credential", identity], env=env, capture_output=True,
                         text=True, timeout=60, check=True)
    return out.stdout.strip()


def wait_until_served(session: zenoh.Session, key: str, timeout: float = 10.0) -> None:
    """Until a queryable matching `key` is known to `session`'s router: a query sent before
    the declaration has propagated finds nobody and ends at once, with no reply."""
    querier = session.declare_querier(key)
    try:
        deadline = time.monotonic() + timeout
        while not querier.matching_status.matching:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no queryable on {key} after {timeout:g} s")
            time.sleep(0.01)
    finally:
        querier.undeclare()


def kill_leftovers(procs: list[subprocess.Popen]) -> None:
    """SIGKILL and reap every process of `procs` still running (a test's `finally`)."""
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)
