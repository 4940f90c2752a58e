"""Re-record the golden recordings on purpose: `python -m recordings.golden [NAME...]`.

Each `recordings/golden/<name>.toml` is run with the fixed run id `golden-<name>` and its
fleet.mcap copied to `recordings/golden/<name>.mcap`, which the test suite replays.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

GOLDEN = Path(__file__).resolve().parent / "golden"
MAX_BYTES = 1024 * 1024


def scenarios() -> list[Path]:
    return sorted(GOLDEN.glob("*.toml"))


def record(toml: Path) -> Path:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "fleet.cli.main", "up", str(toml), "--out", str(out),
               "--run-id", f"golden-{toml.stem.replace('_', '-')}", "--quiet"]
        subprocess.run(cmd, check=True)
        dest = toml.with_suffix(".mcap")
        shutil.copyfile(out / "fleet.mcap", dest)
    size = dest.stat().st_size
    if size > MAX_BYTES:
        raise SystemExit(f"{dest.name} is {size} bytes; golden recordings must stay < 1 MB")
    return dest


def main(argv: list[str]) -> int:
    chosen = [p for p in scenarios() if not argv or p.stem in argv]
    if not chosen:
        print(f"no golden scenario matches {argv}", file=sys.stderr)
        return 2
    for toml in chosen:
        dest = record(toml)
        print(f"recorded {dest.name}: {dest.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
