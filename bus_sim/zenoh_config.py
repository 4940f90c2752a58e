"""Explicit loopback-only Zenoh configurations: no multicast scouting, tcp/127.0.0.1 only."""

from __future__ import annotations

import json
import socket

import zenoh

LOOPBACK = "127.0.0.1"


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
    return cfg


def hub_config(port: int) -> zenoh.Config:
    """The supervisor's router: listens on one loopback port and connects nowhere."""
    return _base("router", [endpoint(port)], [])


def robot_config(hub_endpoint: str) -> zenoh.Config:
    """A robot: a client of the hub, so it listens on nothing and all traffic goes via the hub."""
    cfg = _base("client", [], [hub_endpoint])
    # Keep retrying the hub for a while at start-up instead of failing at once.
    cfg.insert_json5("connect/timeout_ms", "10000")
    return cfg
