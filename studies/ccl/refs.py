"""A run's stage references in a process of its own: `python -m studies.ccl.refs TOML OUT J...`.

The science run's engine task (studies.ccl.science) starts two of these after its fleet, every
other scenario each (each builds the world once; training is single-threaded, so one process
would leave a core idle). Each scenario's references are computed on their own, so the split
changes no value. Writes {str(j): rows} (fleet.modes.ccl.ceilings.stage_references) to OUT.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from fleet.modes.ccl.ceilings import stage_references
from fleet.scenario import parse


def references_of(toml: Path, scenarios: list[int]) -> dict[str, Any]:
    """The stage references of these scenarios of the scenario file `toml`."""
    sc = parse(toml.read_text(), str(toml))
    return stage_references(sc.world, sc.learning, sc.seed, scenarios, sc.ccl.teachers)


def main(argv: list[str]) -> int:
    if len(argv) < 3:
        print("usage: python -m studies.ccl.refs SCENARIO.toml OUT.json J [J ...]",
              file=sys.stderr)
        return 2
    try:
        scenarios = [int(j) for j in argv[2:]]
    except ValueError:
        print(f"studies.ccl.refs: scenarios must be integers, got {argv[2:]}", file=sys.stderr)
        return 2
    out = Path(argv[1])
    out.write_text(json.dumps(references_of(Path(argv[0]), scenarios)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
