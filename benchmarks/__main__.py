"""Run every benchmark at small sizes and print one table: name, metric, value, baseline, ratio.

    python -m benchmarks [--only NAME ...] [--list]

Each benchmark runs as its own command (a fresh interpreter, exactly as docs/benchmarks.md
gives it, with small sizes), and its output is read back into rows; every row's baseline was
measured in the same run of the same command. The full-size figures and their commands are
in docs/benchmarks.md. Exit code 1 if a benchmark failed (its row says so).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from benchmarks.common import Row, load, python

NUM = r"([-+0-9.,e]+)"


def _f(s: str) -> float:
    return float(s.replace(",", ""))


def _find(pattern: str, text: str) -> re.Match[str]:
    m = re.search(pattern, text, re.MULTILINE)
    if m is None:
        raise ValueError(f"output has no line matching {pattern!r}")
    return m


def rows_roundtrip(out: str) -> list[Row]:
    raw = _find(rf"raw zenoh get : median\s+{NUM} us\s+p90\s+{NUM} us", out)
    agent = _find(rf"agent stack   : median\s+{NUM} us\s+p90\s+{NUM} us", out)
    base = "raw zenoh get, same sizes"
    return [Row("roundtrip", "agent request() median, us", _f(agent[1]), _f(raw[1]), "us", base),
            Row("roundtrip", "agent request() p90, us", _f(agent[2]), _f(raw[2]), "us", base)]


def rows_throughput(out: str) -> list[Row]:
    def rate(label: str) -> float:
        return _f(_find(rf"^{re.escape(label)}\s*:\s*{NUM} queries/s\s+{NUM} pseudo", out)[2])

    raw, on, off = (rate("raw zenoh get (same sizes)"), rate("agent, teacher logs MCAP"),
                    rate("agent, no MCAP"))
    students = _find(r"^(\d+) students, one teacher", out)[1]
    return [Row("throughput", f"pseudo-samples/s, {students} students, MCAP on", on, raw, "/s",
                "raw zenoh gets x samples/reply"),
            Row("throughput", "pseudo-samples/s, MCAP on vs off", on, off, "/s",
                "the same with MCAP off")]


def rows_encodings(out: str) -> list[Row]:
    m = _find(rf"^\s*khot\s+f16\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}\s+{NUM}", out)
    per, ratio = _f(m[4]), _f(m[5])
    return [Row("encodings", "khot x + f16 P: encode+decode us/sample", per,
                per / ratio if ratio else None, "us", "f32 buffer copy")]


def rows_dsi(out: str) -> list[Row]:
    ours = _find(rf"^Statistics.solve\s+{NUM} s", out)
    inv = _find(rf"^np.linalg.inv\(R\) @ Q\s+{NUM} s", out)
    dim = _find(r"D=(\d+)", out)[1]
    return [Row("dsi", f"solve W, D={dim}, s", _f(ours[1]), _f(inv[1]), "s", "np.linalg.inv")]


def rows_fuzz(out: str) -> list[Row]:
    rows = []
    for role, per, base in re.findall(
            rf"^(\w+): \d+ messages.*?\n\s+per message {NUM} us; valid-request baseline "
            rf"{NUM} us", out, re.MULTILINE):
        rows.append(Row("fuzz", f"{role}: us per fuzzed message", _f(per), _f(base), "us",
                        "valid request"))
    if not rows:
        raise ValueError("no fuzzing results in the output")
    return rows


def rows_world(out: str) -> list[Row]:
    base = _f(_find(rf"^baseline campus build.*?: {NUM} s", out)[1])
    ctor = _f(_find(rf"^World\(\) construction: {NUM} s", out)[1])
    sessions = _f(_find(rf"^all 27 sessions: \d+ frames in {NUM} s", out)[1])
    b = "campus build (GPS parse)"
    return [Row("world", "World() construction, s", ctor, base, "s", b),
            Row("world", "all 27 sessions, s", sessions, base, "s", b)]


def rows_ccl(out: str) -> list[Row]:
    sup = _f(_find(rf"^baseline supervised .*?: {NUM} s", out)[1])
    cond = _find(rf"^condition strategy=(\w+) n=(\d+).*?: {NUM} s", out)
    return [Row("ccl in-process", f"one condition ({cond[1]}, N={cond[2]}), s", _f(cond[3]),
                sup, "s", "one supervised training")]


def rows_fleet(out: str) -> list[Row]:
    local = _f(_find(rf"^in-process\s*:\s*{NUM} s", out)[1])
    fleet = _f(_find(rf"^fleet\s*:\s*{NUM} s", out)[1])
    return [Row("fleet vs in-process", "the same conditions through the fleet, s", fleet, local,
                "s", "in-process engine")]


def rows_heap(out: str) -> list[Row]:
    def cpu(arm: str) -> float:
        return _f(_find(rf"^\s*heap setting {arm}\s*: CPU per distillation .*?median {NUM} s",
                        out)[1])

    return [Row("heap", "CPU per distillation, heap setting on, s", cpu("on"), cpu("off"), "s",
                "the same with glibc's defaults")]


def rows_engine(out: str) -> list[Row]:
    m = _find(rf"^per run\s*: direct {NUM} ms, engine {NUM} ms", out)
    return [Row("studies engine", "ms per null run through the engine", _f(m[2]), _f(m[1]),
                "ms", "the same runs started directly")]


@dataclass(frozen=True)
class Bench:
    name: str
    argv: list[str]
    parse: Callable[[str], list[Row]]


BENCHES = [
    Bench("roundtrip", ["-m", "benchmarks.bench_roundtrip", "--n", "1000"], rows_roundtrip),
    Bench("throughput", ["-m", "benchmarks.bench_throughput", "--seconds", "3", "--rounds", "2"],
          rows_throughput),
    Bench("encodings", ["-m", "benchmarks.bench_encodings", "--classes", "64", "--n", "500"],
          rows_encodings),
    Bench("dsi", ["-m", "benchmarks.bench_dsi", "--dim", "1024", "--classes", "64", "--samples",
                  "2000", "--repeat", "3", "--parts", "solve"], rows_dsi),
    Bench("fuzz", ["-m", "benchmarks.bench_fuzz", "--count", "1000"], rows_fuzz),
    Bench("world", ["-m", "benchmarks.bench_world"], rows_world),
    Bench("ccl", ["-m", "benchmarks.bench_ccl_inprocess", "--skip-distill", "--strategies", "rr",
                  "--n", "5"], rows_ccl),
    Bench("heap", ["-m", "benchmarks.bench_heap", "--rounds", "2", "--n", "1000"], rows_heap),
    Bench("engine", ["-m", "benchmarks.bench_engine", "--null", "10", "60", "--repeat", "1",
                     "--smoke", "0"], rows_engine),
    Bench("fleet", ["-m", "benchmarks.bench_fleet_vs_inprocess", "--strategies", "rr", "--n", "2",
                    "--hidden", "256"], rows_fleet),
]


def run(bench: Bench, timeout: float) -> tuple[list[Row], str | None, float]:
    t0 = time.perf_counter()
    proc = python(bench.argv, stdout=-1, stderr=-1)
    try:
        out, err = proc.communicate(timeout=timeout)
    except Exception:  # noqa: BLE001 - a hung benchmark is a failed row, not a hung table
        proc.kill()
        proc.communicate()
        return [], f"timed out after {timeout:g} s", time.perf_counter() - t0
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (err or out).strip().splitlines()[-1:] or ["no output"]
        return [], f"exit {proc.returncode}: {tail[0][:120]}", wall
    try:
        return bench.parse(out), None, wall
    except ValueError as e:
        return [], str(e), wall


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def table(rows: list[tuple[Row, str]]) -> str:
    lines = ["| name | metric | value | baseline (same run) | ratio |", "|---|---|---|---|---|"]
    for r, note in rows:
        if note:
            lines.append(f"| {r.name} | {note} | - | - | - |")
            continue
        ratio = "-" if r.ratio is None else f"{r.ratio:.3f}"
        lines.append(f"| {r.name} | {r.metric} | {_fmt(r.value)} | {_fmt(r.baseline)} "
                     f"({r.baseline_name}) | {ratio} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=[b.name for b in BENCHES])
    ap.add_argument("--list", action="store_true", help="print the commands and exit")
    ap.add_argument("--timeout", type=float, default=600, help="seconds per benchmark")
    args = ap.parse_args()
    benches = [b for b in BENCHES if not args.only or b.name in args.only]
    if args.list:
        for b in benches:
            print(f"{b.name:12s} python {' '.join(b.argv)}")
        return 0
    print(f"load average before: {load()}", flush=True)
    out: list[tuple[Row, str]] = []
    failed = False
    for b in benches:
        rows, error, wall = run(b, args.timeout)
        print(f"  {b.name:12s} {wall:6.1f} s  python {' '.join(b.argv)}"
              + (f"  FAILED: {error}" if error else ""), file=sys.stderr, flush=True)
        if error:
            failed = True
            out.append((Row(b.name, "", 0.0), f"FAILED: {error}"))
        out.extend((r, "") for r in rows)
    print(table(out))
    print(f"load average after: {load()}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
