"""`fleet hub`: a standalone hub (a Zenoh router) that robots join and other hubs mesh with.

It admits each identity of the fleet (robots, supervisors, outsiders, other hubs) with its own
credential derived from $FLEET_SECRET, lets each do only what its role may (bus_sim.identity),
proves the `hub` identity to the hubs it `--connect`s to, and runs until Ctrl-C or SIGTERM.
It prints one line: where it listens, what it meshes with, how many identities it admits and
where their credentials come from (never a credential). docs/deploy.md.
"""

from __future__ import annotations

import signal
import sys
import threading

from bus_sim.identity import (
    CREDENTIAL_ENV,
    HUB,
    SECRET_ENV,
    Credentials,
    FleetSecret,
    own_credentials,
    user_dictionary,
)
from bus_sim.zenoh_mesh import (
    EndpointError,
    Tls,
    check_listen,
    open_session,
    parse_endpoint,
    router_config,
)
from fleet.deploy.hub import fleet_access
from fleet.run.context import EXIT_FAILED, EXIT_INVALID, EXIT_OK


def fleet_secret(command: str) -> FleetSecret | None:
    """The fleet secret from $FLEET_SECRET; None (and a message) if it is not set or bad."""
    try:
        secret = FleetSecret.from_env()
    except ValueError as e:
        print(f"{command}: ${SECRET_ENV}: {e}", file=sys.stderr)
        return None
    if secret is None:
        print(f"{command}: set {SECRET_ENV} to the fleet secret (the same on every hub of the "
              "fleet; it is never printed or written)", file=sys.stderr)
    return secret


def identity_credentials(command: str, identity: str) -> Credentials | None:
    """This command's credential as `identity`: $FLEET_CREDENTIAL if it is that identity's,
    else derived from $FLEET_SECRET; None (and a message) if neither is there or fits."""
    try:
        creds = own_credentials(identity)
    except ValueError as e:
        print(f"{command}: {e}", file=sys.stderr)
        return None
    if creds is None:
        print(f"{command}: set {SECRET_ENV} to the fleet secret, or {CREDENTIAL_ENV} to "
              f"{identity!r}'s credential (`fleet credential {identity}` prints it)",
              file=sys.stderr)
    return creds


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
    secret = fleet_secret("fleet hub")
    if secret is None:
        return EXIT_INVALID
    ids, acl = fleet_access()
    try:
        listen = [check_listen(e) for e in listen]
        plain = [e for e in connect if not e.startswith("tls/")]
        if plain:  # the hub it reaches is known by its certificate (bus_sim.identity)
            raise EndpointError(f"--connect {plain[0]}: hubs mesh over tls/ only (the hub "
                                "reached is recognised by its certificate)")
        tls = hub_tls(listen, tls_dir, tls_cert, tls_key, tls_ca)
        with user_dictionary(secret, ids) as users:
            cfg = router_config(listen, connect, secret.credentials(HUB), users, tls, acl=acl)
            session = open_session(cfg, "fleet hub", listening=True)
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
        print(f"fleet hub: listening on {', '.join(listen)}{mesh}; {len(ids)} identities, "
              f"credentials derived from ${SECRET_ENV}{ca}; Ctrl-C stops it", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
    print("fleet hub: stopped", file=sys.stderr)
    return EXIT_OK


def credential_command(identity: str) -> int:
    """Print `identity:password`, the credential of `identity` (for a client written from
    the docs, an outsider's, or a robot started by hand); needs $FLEET_SECRET."""
    ids, _ = fleet_access()
    if identity not in ids:
        print(f"fleet credential: {identity!r} is no identity of the fleet (robots of any "
              "plan, supervisor, supervisor-j<j>, clock, outsider, hub)", file=sys.stderr)
        return EXIT_INVALID
    secret = fleet_secret("fleet credential")
    if secret is None:
        return EXIT_INVALID
    c = secret.credentials(identity)
    print(f"{c.user}:{c.password}")
    return EXIT_OK
