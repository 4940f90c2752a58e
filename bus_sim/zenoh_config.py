"""Explicit loopback-only Zenoh configurations: no multicast scouting, tcp/127.0.0.1 only.

Who may connect and what each identity may do is bus_sim.identity's: Zenoh's user/password
authentication (a challenge-response; no password crosses a link) with one credential per
identity, and the hub's access control.
"""

from __future__ import annotations

import json
import socket

import zenoh

from bus_sim.identity import Credentials

LOOPBACK = "127.0.0.1"
# Zenoh declares a peer dead when it hears nothing from it for a lease (default 10 s), and
# closes a link whose send queue stays full for wait_before_close (default 5 s, with
# CongestionControl.BLOCK). The supervisor hosts the hub: stopped by Ctrl-Z for 20 s, it used
# to lose every robot (and the run). Measured here (hub process SIGSTOPped while a query is
# pending): with the defaults a pause of 8 s already loses the query; a 60 s lease survives
# 20 s and a 600 s lease 90 s with a small reply, but an 8 MB reply sent during a 20 s pause
# is lost unless wait_before_close is raised too. Both are 600 s here. The cost: a hung
# (SIGSTOPped) process keeps its liveliness token for up to 600 s and a sender to it may
# block that long (queries still end at their own timeout); a dead process loses its token
# at once (its TCP connection closes), and the fleet detects dead robots by their exit.
LEASE_MS = 600_000
KEEP_ALIVE = 4  # keep-alive messages per lease
WAIT_BEFORE_CLOSE_US = LEASE_MS * 1000


def free_port() -> int:
    """An ephemeral loopback port for the hub to listen on (zenoh does not report port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK}:{port}"


def check_loopback(ep: str) -> str:
    """Refuse any endpoint that is not TCP on the IPv4 loopback range."""
    if not ep.startswith("tcp/127."):
        raise ValueError(f"endpoint {ep!r} is not tcp on 127.0.0.0/8; only loopback is allowed")
    return ep


def _base(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([check_loopback(e) for e in listen]))
    cfg.insert_json5("connect/endpoints", json.dumps([check_loopback(e) for e in connect]))
    cfg.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    cfg.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    cfg.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                     str(WAIT_BEFORE_CLOSE_US))
    # No shared-memory transport: every session would map its own 16 MiB segment in
    # /dev/shm (measured: 18 MB PSS per robot of a 64-robot fleet); loopback TCP carries all.
    cfg.insert_json5("transport/shared_memory/enabled", "false")
    return cfg


def _auth(cfg: zenoh.Config, creds: Credentials) -> None:
    creds.check()
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(creds.user))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(creds.password))


def hub_config(port: int, dictionary_file: str | None = None,
               acl: dict | None = None) -> zenoh.Config:
    """The supervisor's router: listens on one loopback port and connects nowhere.

    With `dictionary_file` (lines `user:password`) it admits only sessions that hold one; with
    `acl` (bus_sim.identity.access_control) each identity does only what it may.
    """
    cfg = _base("router", [endpoint(port)], [])
    if dictionary_file is not None:
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(dictionary_file))
    if acl is not None:
        cfg.insert_json5("access_control", json.dumps(acl))
    return cfg


def robot_config(hub_endpoint: str, credentials: Credentials | None = None) -> zenoh.Config:
    """A robot: a client of the hub, so it listens on nothing and all traffic goes via the hub."""
    cfg = _base("client", [], [hub_endpoint])
    # Keep retrying the hub for a while at start-up instead of failing at once.
    cfg.insert_json5("connect/timeout_ms", "10000")
    if credentials is not None:
        _auth(cfg, credentials)
    return cfg
