"""The `fleet` command: one subcommand per entry of COMMANDS (`fleet --help` lists them)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bus_sim.zenoh_mesh import DEFAULT_LISTEN
from fleet import scenario as scenario_mod
from fleet.run.context import EXIT_INTERRUPTED, EXIT_INVALID
from fleet.run.results import package_version
from fleet.scenario import conditions as conditions_mod


def _tls_ca(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tls-ca", default="", metavar="FILE",
                   help="root CA certificate (PEM) that verifies a tls/ hub")


def _service_parsers(sub: argparse._SubParsersAction) -> None:
    """The service subcommands: `hub`, `robot`, `status`, `down` (docs/deploy.md)."""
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
    cr = sub.add_parser("credential", help="print an identity's credential (identity:password) "
                        "derived from $FLEET_SECRET, e.g. for an outsider's client")
    cr.add_argument("identity", help="outsider, a robot id, supervisor, clock, hub ...")


def _up_connect_options(up: argparse.ArgumentParser) -> None:
    """`fleet up --connect`: run on an existing hub, adopting robots already serving there."""
    up.add_argument("--connect", metavar="ENDPOINT", help="drive the fleet on this existing "
                    "hub: robots of the run (--run-id) already serving there are used, only "
                    "the missing ones are spawned")
    _tls_ca(up)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="fleet", description="A multi-robot Continual Communicative Learning fleet "
        "(simulated world, robots as processes over Zenoh). Commands: "
        + ", ".join(COMMANDS) + ".", epilog="`fleet COMMAND --help` gives a command's "
        "options; README.md and docs/ say what each one does.")
    p.add_argument("--version", action="version", version=f"fleet {package_version()}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    up = sub.add_parser("up", help="launch a fleet on a scenario (default: embedded quickstart)")
    up.add_argument("scenario", nargs="?", help="scenario TOML file")
    up.add_argument("--out", help="run folder, new or empty (default "
                    "runs/<scenario>-<timestamp>/)")
    up.add_argument("--force", action="store_true", help="run in a --out that holds files: "
                    "they are moved (not deleted) to a sibling <out>.replaced-<time>/")
    up.add_argument("--run-id", help="run id used in every key expression (default: random)")
    up.add_argument("--quiet", action="store_true", help="no progress display")
    up.add_argument("--only", metavar="KEY=VALUE[,KEY=VALUE...]",
                    help="run only these conditions, e.g. strategy=rr,n=10,scenario=0")
    up.add_argument("--rerun", action="store_true", help="stream a live view to a spawned viewer")
    up.add_argument("--rerun-save", metavar="FILE", help="save the live Rerun view to FILE.rrd")
    _up_connect_options(up)
    view = sub.add_parser("view", help="convert a recording to a Rerun .rrd file")
    view.add_argument("mcap", help="a run's fleet.mcap")
    view.add_argument("-o", "--output", required=True, help="the .rrd file to write")
    view.add_argument("--force", action="store_true", help="overwrite an existing output")
    exp = sub.add_parser("export", help="re-encode a recording (JSON + JSON Schema: Foxglove)")
    exp.add_argument("mcap", help="a run's fleet.mcap")
    exp.add_argument("--json", action="store_true", help="JSON messages, a JSON Schema per kind")
    exp.add_argument("-o", "--output", required=True, help="the .mcap file to write")
    exp.add_argument("--force", action="store_true", help="overwrite an existing output")
    world = sub.add_parser("world", help="build the world, write world.json and a map PNG")
    world.add_argument("scenario", nargs="?", help="scenario TOML file")
    world.add_argument("--out", required=True, help="output folder")
    rep = sub.add_parser("report", help="KT cost of a recording: per link, kind and stage")
    rep.add_argument("mcap", help="a run's fleet.mcap")
    rep.add_argument("--json", action="store_true", help="machine-readable output")
    rp = sub.add_parser("replay", help="re-run a recording and compare every message")
    rp.add_argument("mcap", help="a run's fleet.mcap")
    rp.add_argument("--out", help="folder for the replay run (default: a temporary folder)")
    rp.add_argument("--quiet", action="store_true", help="no progress display")
    rp.add_argument("--exact", action="store_true",
                    help="demand byte-identical messages (default: equivalent passes)")
    rp.add_argument("--live", action="store_true",
                    help="replay the whole fleet as processes over Zenoh, re-sending the "
                    "supervisor's requests (default: each robot alone on its recorded inputs)")
    check = sub.add_parser("check", help="validate a scenario file and exit")
    check.add_argument("scenario", nargs="?", help="scenario TOML file")
    merge = sub.add_parser("merge", help="assemble a run folder whose supervisor was killed: "
                           "fleet.mcap and results.json from what its robots wrote")
    merge.add_argument("run", help="the run folder")
    _service_parsers(sub)
    return p


def _say(prefix: str, message: object) -> None:
    """Every line of an error message, each prefixed with the command."""
    for line in str(message).splitlines() or [""]:
        print(f"{prefix}: {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    args.argv = argv
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:  # Ctrl-C outside a fleet run (which handles its own)
        print(f"fleet {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _world(args: argparse.Namespace) -> int:
    from fleet.cli.world import world_command

    return world_command(args.scenario, args.out)


def _view(args: argparse.Namespace) -> int:
    from fleet.cli.view import view_command

    return view_command(args.mcap, args.output, args.force)


def _export(args: argparse.Namespace) -> int:
    from fleet.cli.view import export_command

    return export_command(args.mcap, args.output, args.json, args.force)


def _replay(args: argparse.Namespace) -> int:
    from fleet.cli.replay import replay_command

    return replay_command(args.mcap, args.out, args.quiet, exact=args.exact, live=args.live)


def _report(args: argparse.Namespace) -> int:
    from fleet.cli.report import report_command

    return report_command(args.mcap, args.json)


def _merge(args: argparse.Namespace) -> int:
    from fleet.cli.merge import merge_command

    return merge_command(Path(args.run))


def _hub(args: argparse.Namespace) -> int:
    from fleet.cli.hub import hub_command

    return hub_command(args.listen or [DEFAULT_LISTEN], args.connect, args.tls_dir,
                       args.tls_cert, args.tls_key, args.tls_ca)


def _robot(args: argparse.Namespace) -> int:
    from fleet.cli.robot import robot_command

    return robot_command(args.scenario, args.robot, args.run, args.connect, args.out,
                         args.tls_ca)


def _status(args: argparse.Namespace) -> int:
    from fleet.cli.status import status_command

    return status_command(args.connect, args.run, args.json, args.tls_ca)


def _down(args: argparse.Namespace) -> int:
    from fleet.cli.status import down_command

    return down_command(args.connect, args.run, args.tls_ca, args.timeout)


def _load(path: str | None) -> tuple[scenario_mod.Scenario, str] | None:
    """The scenario and its text, or None after its errors were said."""
    try:
        return scenario_mod.load(path)
    except scenario_mod.ScenarioError as e:
        _say("fleet", e)
        return None


def _credential(args: argparse.Namespace) -> int:
    from fleet.cli.hub import credential_command

    return credential_command(args.identity)


def _check(args: argparse.Namespace) -> int:
    from fleet.cli.up import invalid

    loaded = _load(args.scenario)
    if loaded is None:
        return EXIT_INVALID
    sc = loaded[0]
    problems = invalid(sc, None)  # what `fleet up` would refuse too
    for msg in problems:
        _say("fleet", f"invalid run: {msg}")
    if problems:
        return EXIT_INVALID
    print(f"{args.scenario or 'embedded default'}: valid scenario {sc.name!r}")
    return 0


def _up(args: argparse.Namespace) -> int:
    from fleet.cli.up import up

    loaded = _load(args.scenario)
    if loaded is None:
        return EXIT_INVALID
    sc, text = loaded
    only = None
    if args.only is not None:
        try:
            only = conditions_mod.select(conditions_mod.conditions(sc),
                                         conditions_mod.parse_only(args.only))
        except scenario_mod.ScenarioError as e:
            _say("fleet", e)
            return EXIT_INVALID
    if args.out is not None:
        out = Path(args.out)
    else:
        from fleet.run.folder import unique_default

        out = unique_default(Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    rerun = "save" if args.rerun_save else ("spawn" if args.rerun else "off")
    command = "fleet " + " ".join(args.argv if args.argv is not None else sys.argv[1:])
    return up(sc, text, out, run_id=args.run_id, quiet=args.quiet, rerun=rerun, only=only,
              rerun_file=Path(args.rerun_save) if args.rerun_save else None, command=command,
              force=args.force, connect=args.connect, tls_ca=args.tls_ca)


# One dispatch table: a command's name -> the function that runs it (each imports its
# module when called, so `fleet check` does not load torch or zenoh).
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "up": _up, "check": _check, "view": _view, "export": _export, "world": _world,
    "report": _report, "replay": _replay, "merge": _merge, "hub": _hub, "robot": _robot,
    "status": _status, "down": _down, "credential": _credential,
}


if __name__ == "__main__":
    sys.exit(main())
