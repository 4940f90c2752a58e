"""The service commands of the `fleet` CLI: `hub`, `robot`, `status`, `down`, `up --connect`."""

from __future__ import annotations

import argparse

from bus_sim.zenoh_mesh import DEFAULT_LISTEN

COMMANDS = ("hub", "robot", "status", "down")


def _tls_ca(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tls-ca", default="", metavar="FILE",
                   help="root CA certificate (PEM) that verifies a tls/ hub")


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add the service subcommands to the `fleet` parser."""
    hub = sub.add_parser("hub", help="a standalone hub (zenoh router) until Ctrl-C; meshes "
                         "with other hubs (docs/deploy.md)")
    hub.add_argument("--listen", action="append", metavar="ENDPOINT",
                     help=f"tcp/ADDR:PORT or tls/ADDR:PORT to listen on, repeatable "
                     f"(default {DEFAULT_LISTEN}; never a wildcard address)")
    hub.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                     help="another hub to mesh with, repeatable")
    hub.add_argument("--tls-dir", metavar="DIR", help="make (or reuse) the fleet CA in DIR "
                     "and a certificate for this hub's tls/ addresses")
    hub.add_argument("--tls-cert", metavar="FILE", help="this hub's certificate chain (PEM)")
    hub.add_argument("--tls-key", metavar="FILE", help="its private key (PEM)")
    hub.add_argument("--tls-ca", metavar="FILE", help="root CA that verifies the hubs we "
                     "--connect to (default with --tls-dir: DIR/ca.pem)")
    rob = sub.add_parser("robot", help="one robot of a scenario's plan as a service on a hub")
    rob.add_argument("scenario", nargs="?", help="scenario TOML file (default: quickstart)")
    rob.add_argument("--id", required=True, dest="robot", help="its id in the plan, e.g. "
                     "teacher1")
    rob.add_argument("--run", required=True, help="the run id it serves in")
    rob.add_argument("--connect", required=True, metavar="ENDPOINT", help="its hub")
    rob.add_argument("--out", metavar="DIR", help="its logs go to DIR/robots/ (default "
                     "runs/<run>/)")
    _tls_ca(rob)
    st = sub.add_parser("status", help="the robots alive on a hub (and its mesh)")
    st.add_argument("--connect", required=True, metavar="ENDPOINT", help="a hub")
    st.add_argument("--run", help="only this run")
    st.add_argument("--json", action="store_true", help="machine-readable output")
    _tls_ca(st)
    dn = sub.add_parser("down", help="shut the robots alive on a hub down, students first")
    dn.add_argument("--connect", required=True, metavar="ENDPOINT", help="a hub")
    dn.add_argument("--run", help="only this run")
    dn.add_argument("--timeout", type=float, default=60.0,
                    help="seconds each robot has to answer and leave (default 60)")
    _tls_ca(dn)


def add_up_options(up: argparse.ArgumentParser) -> None:
    """`fleet up --connect`: run on an existing hub, adopting robots already serving there."""
    up.add_argument("--connect", metavar="ENDPOINT", help="drive the fleet on this existing "
                    "hub: robots of the run (--run-id) already serving there are used, only "
                    "the missing ones are spawned")
    _tls_ca(up)


def dispatch(args: argparse.Namespace) -> int:
    if args.command == "hub":
        from fleet.hub_cmd import hub_command

        return hub_command(args.listen or [DEFAULT_LISTEN], args.connect, args.tls_dir,
                           args.tls_cert, args.tls_key, args.tls_ca)
    if args.command == "robot":
        from fleet.robot_cmd import robot_command

        return robot_command(args.scenario, args.robot, args.run, args.connect, args.out,
                             args.tls_ca)
    from fleet.status_cmd import down_command, status_command

    if args.command == "status":
        return status_command(args.connect, args.run, args.json, args.tls_ca)
    return down_command(args.connect, args.run, args.tls_ca, args.timeout)
