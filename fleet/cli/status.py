"""`fleet status` and `fleet down`: the robots alive on a hub (and its mesh); stop them."""

from __future__ import annotations

import json
import sys

from bus_sim.identity import OUTSIDER
from fleet.cli.hub import identity_credentials
from fleet.deploy.client import HubClient, shutdown_order
from fleet.run.context import EXIT_FAILED, EXIT_INVALID, EXIT_OK
from protocol import keys
from protocol import messages as m
from protocol.envelope import ProtocolError


def _client(command: str, endpoint: str, run: str | None, tls_ca: str,
            identity: str) -> HubClient | int:
    """A session on the hub, or the exit code: 2 for bad input (a run id, the credential, the
    endpoint), 1 if the hub is unreachable."""
    if run is not None:
        try:
            keys.check_id(run, "run id")
        except ValueError as e:
            print(f"{command}: {e}", file=sys.stderr)
            return EXIT_INVALID
    creds = identity_credentials(command, identity)
    if creds is None:
        return EXIT_INVALID
    try:
        return HubClient(endpoint, creds, tls_ca=tls_ca, ident=identity)
    except ValueError as e:
        print(f"{command}: {e}", file=sys.stderr)
        return EXIT_INVALID
    except ConnectionError as e:
        print(f"{command}: {e}", file=sys.stderr)
        return EXIT_FAILED


def status_command(endpoint: str, run: str | None, as_json: bool, tls_ca: str = "") -> int:
    """List the live robots: run, id, role, session, where; exit 0 (also when none)."""
    client = _client("fleet status", endpoint, run, tls_ca, OUTSIDER)
    if isinstance(client, int):
        return client
    with client:
        rows = [a.row() for a in client.robots(run)]
    if as_json:
        print(json.dumps({"hub": endpoint, "robots": rows}, indent=1))
        return EXIT_OK
    if not rows:
        print(f"no robots alive on {endpoint}" + (f" in run {run}" if run else ""))
        return EXIT_OK
    print(f"{len(rows)} robot(s) alive on {endpoint}:")
    print(f"  {'run':<28} {'id':<14} {'role':<10} {'session':<14} {'how':<8} host/pid")
    for r in rows:
        how = (("service" if r.get("service") else "spawned") if r["answered"]
               else "training" if r.get("preparing") else "busy?")
        where = f"{r['host']}/{r['pid']}" if r["answered"] else f"({r['problem']})"
        print(f"  {r['run']:<28} {r['id']:<14} {r['role'] or '?':<10} "
              f"{_sessions(r.get('sessions', [])):<14} {how:<8} {where}")
    return EXIT_OK


def _sessions(dates: object) -> str:
    """A robot's dates in one column: `2012-01-08`, `2012-01-08 +8` (a DSI node's nine)."""
    if not isinstance(dates, list) or not dates:
        return ""
    return str(dates[0]) + (f" +{len(dates) - 1}" if len(dates) > 1 else "")


def down_command(endpoint: str, run: str | None, tls_ca: str = "",
                 timeout: float = 60.0) -> int:
    """Ask every live robot (of `run`) to shut down, students first; wait for each to go."""
    client = _client("fleet down", endpoint, run, tls_ca, keys.OPERATOR)
    if isinstance(client, int):
        return client
    failed = 0
    with client:
        found = client.robots(run)
        for a in found:
            if a.preparing:  # no control endpoint yet: said, not asked
                print(f"{a.robot} of run {a.run} is still training; run `fleet down` again "
                      "once it serves", file=sys.stderr)
        robots = shutdown_order([a for a in found if not a.preparing])
        if not robots:
            print(f"no robots alive on {endpoint}" + (f" in run {run}" if run else ""))
        for a in robots:
            role = a.describe()
            try:
                client.ask(a.run, a.robot, keys.CONTROL, m.Shutdown(reason="fleet down"),
                           timeout)
            except (TimeoutError, ProtocolError) as e:
                print(f"fleet down: {a.robot} ({role}, run {a.run}) refused or did not "
                      f"answer: {e}", file=sys.stderr)
                failed += 1
                continue
            if client.gone(a.run, a.robot, timeout):
                print(f"{a.robot} ({role}, run {a.run}): shut down")
            else:
                print(f"fleet down: {a.robot} acknowledged but is still alive after "
                      f"{timeout:g} s", file=sys.stderr)
                failed += 1
    return EXIT_FAILED if failed else EXIT_OK
