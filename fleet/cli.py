"""The `fleet` command: `fleet up [SCENARIO]`, `check`, `report`, `replay`, `merge`, `world`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fleet import conditions as conditions_mod
from fleet import scenario as scenario_mod
from fleet import service_cli
from fleet.run_types import EXIT_INTERRUPTED, EXIT_INVALID


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fleet", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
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
    service_cli.add_up_options(up)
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
    service_cli.add_parsers(sub)
    return p


def _say(prefix: str, message: object) -> None:
    """Every line of an error message, each prefixed with the command."""
    for line in str(message).splitlines() or [""]:
        print(f"{prefix}: {line}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _main(args, argv)
    except KeyboardInterrupt:  # Ctrl-C outside a fleet run (which handles its own)
        print(f"fleet {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(args: argparse.Namespace, argv: list[str] | None) -> int:
    if args.command in service_cli.COMMANDS:
        return service_cli.dispatch(args)
    if args.command == "world":
        from fleet.world_cmd import world_command

        return world_command(args.scenario, args.out)
    if args.command in ("view", "export"):
        from fleet.view_cmd import export_command, view_command

        if args.command == "view":
            return view_command(args.mcap, args.output, args.force)
        return export_command(args.mcap, args.output, args.json, args.force)
    if args.command == "replay":
        from fleet.replay_cmd import replay_command

        return replay_command(args.mcap, args.out, args.quiet, exact=args.exact,
                              live=args.live)
    if args.command == "report":
        from fleet.report_cmd import report_command

        return report_command(args.mcap, args.json)
    if args.command == "merge":
        from fleet.merge_cmd import merge_command

        return merge_command(Path(args.run))
    try:
        sc, text = scenario_mod.load(args.scenario)
    except scenario_mod.ScenarioError as e:
        _say("fleet", e)
        return EXIT_INVALID
    from fleet.up import invalid, up

    if args.command == "check":
        problems = invalid(sc, None)  # what `fleet up` would refuse too
        for msg in problems:
            _say("fleet", f"invalid run: {msg}")
        if problems:
            return EXIT_INVALID
        print(f"{args.scenario or 'embedded default'}: valid scenario {sc.name!r}")
        return 0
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
        from fleet.run_folder import unique_default

        out = unique_default(Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    rerun = "save" if args.rerun_save else ("spawn" if args.rerun else "off")
    command = "fleet " + " ".join(argv if argv is not None else sys.argv[1:])
    return up(sc, text, out, run_id=args.run_id, quiet=args.quiet, rerun=rerun, only=only,
              rerun_file=Path(args.rerun_save) if args.rerun_save else None, command=command,
              force=args.force, connect=args.connect, tls_ca=args.tls_ca)


if __name__ == "__main__":
    sys.exit(main())
