"""`fleet view RUN/fleet.mcap -o X.rrd` and `fleet export RUN/fleet.mcap --json -o X.mcap`."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_INVALID = 0, 1, 2


def _fail(cmd: str, text: str, code: int = EXIT_INVALID) -> int:
    print(f"fleet {cmd}: {text}", file=sys.stderr)
    return code


def _write(cmd: str, src: str, out: str, force: bool,
           convert: Callable[[Path, Path], dict]) -> tuple[int, dict | None]:
    """Check the paths, convert into a temporary file beside `out`, then move it in place:
    bad input changes nothing on disk."""
    from recordings.fleet_file import BadRecording, open_recording, recording_path

    o = Path(out)
    try:
        s = recording_path(src)  # a run folder names its fleet.mcap
    except BadRecording as e:
        return _fail(cmd, str(e)), None
    if o.exists() and s.exists() and o.resolve() == s.resolve():
        return _fail(cmd, f"the output {o} is the input; choose another -o"), None
    if o.exists() and not force:
        return _fail(cmd, f"{o} exists; remove it or pass --force"), None
    if o.is_dir():
        return _fail(cmd, f"{o} is a folder"), None
    if not o.parent.is_dir():
        return _fail(cmd, f"no folder {o.parent} for the output"), None
    try:
        open_recording(s)  # every problem with the input, in one line
    except BadRecording as e:
        return _fail(cmd, str(e)), None
    tmp = o.with_name(f".{o.name}.{os.getpid()}.tmp")
    try:
        info = convert(s, tmp)
        os.replace(tmp, o)
    except (BadRecording, ValueError) as e:
        return _fail(cmd, f"{s}: {e}"), None
    except (OSError, RuntimeError) as e:
        return _fail(cmd, f"cannot write {o}: {e}", EXIT_FAILED), None
    finally:
        tmp.unlink(missing_ok=True)
    return EXIT_OK, info


def view_command(src: str, out: str, force: bool = False) -> int:
    from recordings.rerun_convert import mcap_to_rrd

    code, info = _write("view", src, out, force, mcap_to_rrd)
    if info is not None:
        note = "; plan inferred from the messages (older recording)" if info["inferred_plan"] \
            else ""
        print(f"{out}: {info['messages']} messages, {info['robots']} robots, "
              f"{info['stages']} stage reports{note}", file=sys.stderr)
    return code


def export_command(src: str, out: str, as_json: bool, force: bool = False) -> int:
    if not as_json:
        return _fail("export", "choose a format: --json (the only one so far)")
    from recordings.json_export import export_json

    code, info = _write("export", src, out, force, export_json)
    if info is not None:
        print(f"{out}: {info['messages']} JSON messages on {info['channels']} channels, "
              f"{info['schemas']} JSON schemas ({info['undecodable']} undecodable)",
              file=sys.stderr)
    return code
