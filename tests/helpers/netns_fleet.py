"""A fleet across the hosts of tests/helpers/netns.py: three namespaces in a star around A, a
`fleet hub` on each, meshed over TLS, and robots served on B and C with `fleet robot`.

The hubs: A listens on its two links, B and C connect to A (TLS both ways, one CA the first
hub makes); each hub also listens on its host's loopback, where that host's robots connect.
Every hub and robot has its own identity, derived from the fleet secret (bus_sim/identity.py).
"""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.helpers.fleet_runs import fleet_cmd
from tests.helpers.netns import Hosts, cannot_make_namespaces

MESH_PORT, LOCAL = 7448, "tcp/127.0.0.1:7447"  # hubs mesh over TLS; a host's robots use lo


def three_hosts() -> Iterator[Hosts]:
    """Hosts a, b, c (a at the centre) for a module fixture; skips (saying why) where
    namespaces cannot be made; always deletes them."""
    reason = cannot_make_namespaces()
    if reason is not None:
        pytest.skip(f"multi-host test needs network namespaces: {reason}")
    try:
        made = Hosts.star(["a", "b", "c"])
    except OSError as e:
        pytest.skip(f"multi-host test: cannot make network namespaces here: {e}")
    try:
        yield made
    finally:
        made.delete()


def open_mesh(hosts: Hosts, tmp: Path) -> dict[str, Any]:
    """A hub per host, meshed; what a test needs to reach it: `env` (the fleet secret),
    `ca`, `hub_a` (A's hub as the supervisor on A joins it, over TLS), `tmp`."""
    env = {**os.environ, "FLEET_SECRET": "multihost-" + secrets.token_hex(8)}
    certs = tmp / "certs"
    listen = {"a": [hosts.addr("a", "b"), hosts.addr("a", "c")],
              "b": [hosts.addr("b", "a")], "c": [hosts.addr("c", "a")]}
    for h in ("a", "b", "c"):  # one after the other: the first makes the fleet's CA
        args = ["hub", "--listen", LOCAL, "--tls-dir", str(certs)]
        args += [a for ip in listen[h] for a in ("--listen", f"tls/{ip}:{MESH_PORT}")]
        if h != "a":
            args += ["--connect", f"tls/{hosts.addr('a', h)}:{MESH_PORT}"]
        hub = hosts.popen(h, fleet_cmd(*args), env=env, text=True, stdout=subprocess.PIPE,
                          stderr=open(tmp / f"hub-{h}.err", "w"))
        line = hub.stdout.readline()
        assert "fleet hub: listening on" in line, (tmp / f"hub-{h}.err").read_text()
    return {"tmp": tmp, "env": env, "ca": str(certs / "ca.pem"),
            "hub_a": f"tls/{hosts.addr('a', 'b')}:{MESH_PORT}"}


def seen_from_a(hosts: Hosts, mesh: dict[str, Any], run: str) -> dict[str, dict[str, Any]]:
    """`fleet status --json` of run `run` as seen from host A: robot id -> its row."""
    st = hosts.run("a", fleet_cmd("status", "--connect", mesh["hub_a"], "--tls-ca", mesh["ca"],
                                  "--run", run, "--json"), env=mesh["env"])
    assert st.returncode == 0, st.stderr
    return {r["id"]: r for r in json.loads(st.stdout)["robots"]}


def serve_robots(hosts: Hosts, mesh: dict[str, Any], scenario: Path, run: str, folder: Path,
                 placement: dict[str, str], role: str, timeout_s: float = 240) -> None:
    """Each robot of `placement` (id -> host) as a `fleet robot` service on its host, on that
    host's hub, logs in folder/host-<h>/; until A sees every one of them answering."""
    start_robots(hosts, mesh, scenario, run, folder, placement)
    await_robots(hosts, mesh, run, placement, role, timeout_s)


def start_robots(hosts: Hosts, mesh: dict[str, Any], scenario: Path, run: str, folder: Path,
                 placement: dict[str, str]) -> None:
    """Start the services of serve_robots, not waiting for them (they prepare meanwhile)."""
    for robot, h in placement.items():
        err = open(folder / f"{robot}.err", "w")
        hosts.popen(h, fleet_cmd("robot", str(scenario), "--id", robot, "--run", run,
                                 "--connect", LOCAL, "--out", str(folder / f"host-{h}")),
                    env=mesh["env"], stdout=err, stderr=err)


def await_robots(hosts: Hosts, mesh: dict[str, Any], run: str, placement: dict[str, str],
                 role: str, timeout_s: float = 240) -> None:
    """Until A sees every robot of `placement` answering, in its role."""
    deadline = time.monotonic() + timeout_s
    while True:
        seen = seen_from_a(hosts, mesh, run)
        if set(seen) == set(placement) and all(r["answered"] for r in seen.values()):
            assert {r["id"]: r["role"] for r in seen.values()} == dict.fromkeys(placement, role)
            return
        assert time.monotonic() < deadline, f"services not all visible from A: {seen}"
        time.sleep(0.5)
