"""`fleet hub`: a standalone hub (a Zenoh router) that robots join and other hubs mesh with.

It admits only sessions holding the fleet's credential (user `fleet`, password
$FLEET_SECRET), proves the same credential to the hubs it `--connect`s to, and runs until
Ctrl-C or SIGTERM. It prints one line: where it listens, what it meshes with, the user and
where the credential comes from (never the credential). docs/deploy.md.
"""

from __future__ import annotations

import signal
import sys
import threading

from bus_sim.zenoh_config import FLEET_USER, SECRET_ENV, Credentials
from bus_sim.zenoh_mesh import (
    EndpointError,
    Tls,
    check_listen,
    open_session,
    parse_endpoint,
    router_config,
    user_dictionary,
)
from fleet.run.context import EXIT_FAILED, EXIT_INVALID, EXIT_OK


def fleet_credentials(command: str) -> Credentials | None:
    """The fleet's credential from $FLEET_SECRET; None (and a message) if it is not set."""
    try:
        creds = Credentials.from_env()
        if creds is not None:
            return creds.check()
    except ValueError as e:
        print(f"{command}: ${SECRET_ENV}: {e}", file=sys.stderr)
        return None
    print(f"{command}: set {SECRET_ENV} to the fleet's credential (the same on every hub and "
          "robot of the fleet; it is never printed or written)", file=sys.stderr)
    return None


def hub_tls(listen: list[str], tls_dir: str | None, cert: str | None, key: str | None,
            ca: str | None) -> Tls | None:
    """TLS files for a hub: generated under `tls_dir`, or the user's own."""
    if tls_dir:
        if cert or key:
            raise EndpointError("give either --tls-dir or --tls-cert/--tls-key, not both")
        from pathlib import Path

        from fleet.deploy.certs import hub_certificate

        hosts = [parse_endpoint(e)[1] for e in listen if e.startswith("tls/")]
        if not hosts:
            raise EndpointError("--tls-dir: no tls/ endpoint to --listen on")
        try:
            tls = hub_certificate(Path(tls_dir), hosts)
        except (OSError, ValueError) as e:
            raise EndpointError(f"--tls-dir {tls_dir}: {e}") from None
        return Tls(ca=ca or tls.ca, cert=tls.cert, key=tls.key)
    if cert or key or ca:
        return Tls(ca=ca or "", cert=cert or "", key=key or "")
    return None


def hub_command(listen: list[str], connect: list[str], tls_dir: str | None = None,
                tls_cert: str | None = None, tls_key: str | None = None,
                tls_ca: str | None = None, stop: threading.Event | None = None) -> int:
    """Serve as a hub until Ctrl-C / SIGTERM (or `stop` is set); the exit code."""
    creds = fleet_credentials("fleet hub")
    if creds is None:
        return EXIT_INVALID
    try:
        listen = [check_listen(e) for e in listen]
        tls = hub_tls(listen, tls_dir, tls_cert, tls_key, tls_ca)
        with user_dictionary(creds) as users:
            cfg = router_config(listen, connect, creds, users, tls)
            session = open_session(cfg, "fleet hub")
    except EndpointError as e:
        print(f"fleet hub: {e}", file=sys.stderr)
        return EXIT_INVALID
    except ConnectionError as e:  # e.g. the port is taken
        print(f"{e}", file=sys.stderr)
        return EXIT_FAILED
    stop = stop or threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        mesh = f"; meshed with {', '.join(connect)}" if connect else ""
        ca = f"; TLS, robots verify it with {tls.ca}" if tls is not None else ""
        print(f"fleet hub: listening on {', '.join(listen)}{mesh}; user {FLEET_USER!r}, "
              f"credential from ${SECRET_ENV}{ca}; Ctrl-C stops it", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
    print("fleet hub: stopped", file=sys.stderr)
    return EXIT_OK
