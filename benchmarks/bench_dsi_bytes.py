"""Bytes per DSI node update against samples per update: raw samples, dense triangle, the smaller.

    python -m benchmarks.bench_dsi_bytes [--dims 256 4096] [--classes 23]
        [--out docs/results/dsi]

For every n (samples in one update) it builds the update a node publishes — `Statistics` of n
unit-norm float32 descriptors with one-hot labels, `to_message` in raw and in dense mode —
splits it exactly as the node does (`protocol.chunks.split`: whole, or 1 MiB chunks), wraps
every sample in its envelope (`protocol.envelope.encode`) and counts the bytes: what the
ledger counts for one update, framing included. The crossing point (the smallest n at which
the raw update outweighs the dense one) is found by bisection on these measured sizes, not
from the formula. Writes bytes.md (table), bytes.png (plot) and bytes.json to --out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from agents.learning.analytic import Statistics
from benchmarks.common import REPO, load
from protocol import chunks, stats
from protocol.envelope import encode

RUN = "paper-dsi-0123abcd"  # an id of the length fleet up gives (name + 8 hex digits)
NS = [1, 10, 30, 100, 200, 300, 1000, 2000, 3000, 5000, 10000, 30000]


def published_bytes(body: stats.StatsBody) -> tuple[int, int]:
    """(bytes, samples) of publishing `body` as a node does (seq, stage as in a run)."""
    total = n = 0
    for i, part in enumerate(chunks.split(body)):
        total += len(encode(part, run=RUN, src="dsi0", dst="everyone", seq=100 + i, stage=13,
                            t=1_765_598_400_000_000_000))
        n += 1
    return total, n


def update(dim: int, classes: int, n: int, mode: str, rng: np.random.Generator
           ) -> stats.StatsBody:
    X = rng.standard_normal((n, dim)).astype(np.float32)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    y = rng.integers(0, classes, n).astype(np.int32)
    if mode == "raw":  # the raw message, whatever its size (what allow_raw = true may send)
        return stats.encode_raw(X, y, classes, seq=7)
    s = Statistics(dim, classes)
    s.update(X, y)
    return s.to_message(allow_raw=False, seq=7)


def raw_bytes(dim: int, classes: int, n: int) -> int:
    """Bytes of a raw update without materialising it: its chunks' sizes are fixed by n."""
    rng = np.random.default_rng(n)
    if n * (4 * dim + 4) <= 64 * chunks.CHUNK_BYTES:
        return published_bytes(update(dim, classes, n, "raw", rng))[0]
    per = published_bytes(update(dim, classes, chunks.CHUNK_BYTES // (4 * dim + 4), "raw",
                                 rng))[0]  # one full chunk's worth, measured
    rows = chunks.CHUNK_BYTES // (4 * dim + 4)
    full, rest = divmod(n, rows)
    tail = published_bytes(update(dim, classes, rest, "raw", rng))[0] if rest else 0
    return full * per + tail  # (a chunk header differs by a few bytes of its numbers)


def crossing(dim: int, classes: int, dense: int) -> int:
    lo, hi = 1, 1
    while raw_bytes(dim, classes, hi) <= dense:
        hi *= 2
    while lo < hi:  # the smallest n with raw > dense
        mid = (lo + hi) // 2
        if raw_bytes(dim, classes, mid) > dense:
            hi = mid
        else:
            lo = mid + 1
    return lo


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dims", type=int, nargs="+", default=[256, 4096])
    ap.add_argument("--classes", type=int, default=23)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "results" / "dsi")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    C = args.classes
    result: dict = {"classes": C, "load": load(), "dims": {}}
    for D in args.dims:
        dense, dense_chunks = published_bytes(update(D, C, 200, "dense", rng))
        rows = []
        for n in NS:
            raw = raw_bytes(D, C, n)
            rows.append({"n": n, "raw": raw, "dense": dense, "min": min(raw, dense),
                         "sends": "raw" if raw < dense else "dense"})
        cross = crossing(D, C, dense)
        result["dims"][D] = {"dense_bytes": dense, "dense_samples": dense_chunks,
                             "dense_arrays": stats.dense_nbytes(D, C),
                             "naive_arrays": stats.naive_nbytes(D, C),
                             "raw_per_sample_arrays": 4 * D + 4, "crossing_n": cross,
                             "rows": rows}
        print(f"D = {D}: dense update {dense:,} B in {dense_chunks} samples; raw outweighs it "
              f"from n = {cross:,}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bytes.json").write_text(json.dumps(result, indent=1))
    (args.out / "bytes.md").write_text(table(result))
    plot(result, args.out / "bytes.png")
    print((args.out / "bytes.md").read_text())
    return 0


def table(r: dict) -> str:
    C = r["classes"]
    out = ["# Bytes per DSI node update against samples per update",
           "",
           "Command: `python -m benchmarks.bench_dsi_bytes --out docs/results/dsi` "
           f"(C = {C} classes, one-hot labels, float32 descriptors). Every number is the sum of "
           "the envelopes a node publishes for one update (one sample, or 1 MiB chunks), "
           "encoded by the fleet's own code (`protocol.chunks.split`, "
           "`protocol.envelope.encode`): what the ledger counts. *raw* = the n samples "
           "(X float32 and int32 labels), what `allow_raw = true` may send; *dense* = R's "
           "upper triangle, Q and diag(YᵀY) as float64, Appendix A's sufficient statistics; "
           "*min* = what a node sends when raw is allowed (the smaller exact encoding). The "
           "crossing point was found by bisection on measured sizes.", ""]
    for D, d in r["dims"].items():
        out += [f"## D = {D}", "",
                f"Dense update: **{d['dense_bytes']:,} B** whatever n ({d['dense_samples']} "
                f"sample(s); arrays {d['dense_arrays']:,} B; the naive full D² + DC floats "
                f"would be {d['naive_arrays']:,} B). Raw: {d['raw_per_sample_arrays']:,} B of "
                f"arrays a sample. **Crossing: n = {d['crossing_n']:,}** — from there on the "
                "dense statistics are also the cheaper exact message.", "",
                "| samples per update n | raw (B) | dense (B) | min(raw, dense) (B) | sent with "
                "allow_raw = true | raw / dense |",
                "|---|---|---|---|---|---|"]
        for row in d["rows"]:
            out.append(f"| {row['n']:,} | {row['raw']:,} | {row['dense']:,} | "
                       f"{row['min']:,} | {row['sends']} | {row['raw'] / row['dense']:.3f} |")
        out.append("")
    return "\n".join(out)


def plot(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(r["dims"]), figsize=(6 * len(r["dims"]), 4.5),
                             squeeze=False)
    for ax, (D, d) in zip(axes[0], r["dims"].items(), strict=True):
        n = [row["n"] for row in d["rows"]]
        ax.loglog(n, [row["raw"] for row in d["rows"]], "o-", label="raw samples")
        ax.loglog(n, [row["dense"] for row in d["rows"]], "s-",
                  label="dense triangle (App. A)")
        ax.loglog(n, [row["min"] for row in d["rows"]], "k--", lw=2.5, alpha=0.5,
                  label="min(raw, dense)")
        ax.axvline(d["crossing_n"], color="grey", ls=":",
                   label=f"crossing n = {d['crossing_n']:,}")
        ax.set_title(f"D = {D}, C = {r['classes']}")
        ax.set_xlabel("samples per node update")
        ax.set_ylabel("bytes published per update")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
