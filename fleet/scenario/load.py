"""Reading a scenario: TOML, finite values, the schema, then settings that would do nothing.

Every error names its key and line; the embedded default is `fleet/data/quickstart.toml`.
"""

from __future__ import annotations

import datetime
import json
import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from fleet.scenario.checks import does_nothing
from fleet.scenario.lines import error_lines
from fleet.scenario.schema import DEFAULT_SCENARIO, Scenario, ScenarioError
from recordings.files import SCENARIO_CAP, InputFileError, read_capped, short

# Bounds on the keys, checked on the text before the TOML parser sees it: tomllib's time and
# memory grow with the square of a dotted key's parts (10 KB of `a.a.a...` took 149 MB, 200 KB
# 7.9 GB), so a 1 MiB file of one such key would meet the OOM killer. No scenario key has more
# than 4 parts or is longer than a few dozen characters.
# Where relative scenario paths are looked for when they are not in the current folder: the
# repository this package runs from (its scenarios/ folder is what the docs name).
REPO = Path(__file__).resolve().parents[2]
MAX_KEY_PARTS = 16
MAX_KEY_CHARS = 1024
_DOTTED = re.compile(r"""(?:(?:[A-Za-z0-9_-]+|"[^"\n]*"|'[^'\n]*')[ \t]*\.[ \t]*)"""
                     + f"{{{MAX_KEY_PARTS}}}")


def default_text() -> str:
    return resources.files("fleet.data").joinpath(DEFAULT_SCENARIO).read_text()


def load(path: str | Path | None, *,
         lacking: set[str] | None = None) -> tuple[Scenario, str]:
    """Parse and validate a scenario file (None = the embedded default); return it and its text.

    The file must be a regular file of at most SCENARIO_CAP bytes (a FIFO, a device such as
    /dev/zero or a huge file is refused before it is read). With a set `lacking`, query
    strategies not installed here are added to it instead of refused (`parse`)."""
    if path is None:
        text, where = default_text(), f"<embedded {DEFAULT_SCENARIO}>"
    else:
        path = locate(path)
        try:
            raw = read_capped(path, SCENARIO_CAP, "scenario")
        except InputFileError as e:
            raise ScenarioError(str(e)) from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ScenarioError(f"{short(str(path))}: scenario is not UTF-8 text") from None
        where = short(str(path))
    return parse(text, where, lacking=lacking), text


def locate(path: str | Path) -> Path:
    """`path` itself if it exists; else, for a relative path such as the docs' own
    `scenarios/fleet8.toml`, the repository's copy (the folder this package is installed
    from), so the docs' commands work from any folder; else ScenarioError saying where it
    looked."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    repo = REPO / p
    if repo.is_file():
        return repo
    raise ScenarioError(f"{short(str(path))}: no such scenario file (looked in the current "
                        f"folder, {Path.cwd()}, and in the repository, {REPO})")


def parse(text: str, where: str = "<scenario>", *,
          lacking: set[str] | None = None) -> Scenario:
    """Validate a scenario: TOML, then finite values only, then the schema with strict types
    (no booleans or strings where numbers belong), then settings that would do nothing.

    A query strategy is a name built in or installed as a plugin; with a set `lacking`, a
    name not installed here is added to it instead (a robot that only serves: it refuses
    that strategy when asked)."""
    too_long = _key_too_long(text)
    if too_long:
        raise ScenarioError(f"{where}: not a scenario: {too_long}")
    try:
        data = tomllib.loads(text)
        errors = list(_renamed(data)) + list(_not_plain_numbers(data, ()))
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{where}: not valid TOML: {short(str(e), 300)}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not a scenario: arrays or tables nested too deeply") \
            from None
    if not errors:
        try:
            # JSON mode + strict: ints stay ints (a bool or "3" is refused), arrays may fill
            # tuples; non-finite floats were refused above.
            sc = Scenario.model_validate_json(
                json.dumps(data), strict=True,
                context=None if lacking is None else {"lacking": lacking})
        except ValidationError as e:
            errors = [(err["loc"], "unknown key" if err["type"] == "extra_forbidden"
                       else err["msg"]) for err in e.errors(include_url=False)]
        else:
            errors = does_nothing(sc)
    if errors:
        raise ScenarioError(error_lines(where, errors, text))
    return sc


def _key_too_long(text: str) -> str | None:
    """Why a key of `text` is out of bounds (its line), or None; linear in the text."""
    for no, line in enumerate(text.splitlines(), start=1):
        if line.count(".") >= MAX_KEY_PARTS - 1 and _DOTTED.search(line):
            return (f"line {no} has a key of more than {MAX_KEY_PARTS} dotted parts (a "
                    "scenario key has at most 4)")
        if len(line) > MAX_KEY_CHARS:
            head = line.lstrip()
            key = head if head.startswith("[") else head.split("=", 1)[0]
            if len(key) > MAX_KEY_CHARS:
                return f"line {no} has a key of more than {MAX_KEY_CHARS} characters"
    return None


def _renamed(data: dict[str, Any]):
    """(loc, why) for a name this schema gave up: the living fleet's mode and table were both
    called "fleet" (as were the package, the CLI and the results' section)."""
    if data.get("mode") == "fleet":
        yield ("mode",), 'mode "fleet" is now called "living": write mode = "living"'
    if "fleet" in data:
        yield ("fleet",), "the [fleet] table is now called [living]: rename it"


def _not_plain_numbers(value: Any, loc: tuple[int | str, ...]):
    """(loc, why) for every infinity, NaN, date or time in the TOML data."""
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _not_plain_numbers(v, (*loc, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _not_plain_numbers(v, (*loc, i))
    elif isinstance(value, float) and not math.isfinite(value):
        yield loc, f"{value} is not a finite number"
    elif isinstance(value, (datetime.date, datetime.time)):
        yield loc, "a date or time is not a scenario value"
