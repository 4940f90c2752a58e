"""DSI where forgetting can show: FT / Replay / ACIL / ACIL-REG on a class-incremental protocol
beside the domain-incremental one, with per-session curves and newest-task accuracy.

``python -m agents.learning.analytic.class_incremental --out docs/results/dsi`` writes
class_incremental.md, class_incremental.json and session_curves.png. Everything follows from
the seeds; the world is simulated (docs/world.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .experiment import (
    METHOD_ORDER,
    MethodFactory,
    MethodResult,
    Task,
    class_incremental_tasks,
    new_class_fraction,
    provenance,
    run_protocol,
    table_markdown,
    world_tasks,
)

PROTOCOLS = ("domain", "class")
PROTOCOL_TITLE = {"domain": "Domain-incremental (every session drives the whole campus)",
                  "class": "Class-incremental (each district's sessions bring new places)"}
BACKBONE_LABEL = {"netvlad": "NetVLAD-like (simulated)", "anyloc": "AnyLoc-like (simulated)",
                  "mixvpr": "MixVPR-like (simulated)"}


def task_split_accuracy(acc: np.ndarray, tasks: Sequence[Task], t: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Split the per-session accuracy ``acc`` [t+1, H] after session t into (accuracy on the
    newest task's sessions, accuracy on the earlier tasks' sessions), each [H], means over
    sessions; NaN for earlier tasks while there are none. A session with task_id None is its
    own task."""
    cur = tasks[t].task_id
    newest = np.array([s == t or (cur is not None and tasks[s].task_id == cur)
                       for s in range(t + 1)])
    old = acc[~newest].mean(axis=0) if (~newest).any() else np.full(acc.shape[1], np.nan)
    return acc[newest].mean(axis=0), old


def session_curves(res: MethodResult, tasks: Sequence[Task]) -> dict[str, np.ndarray]:
    """Per evaluated session, in order: average accuracy, accuracy on the newest task and on
    the earlier tasks, each [sessions evaluated, H]; and the 1-based session numbers."""
    steps = sorted(res.avg_acc)
    split = [task_split_accuracy(res.per_session[t], tasks, t) for t in steps]
    return {"session": np.array(steps) + 1,
            "avg_acc": np.stack([res.avg_acc[t] for t in steps]),
            "newest": np.stack([a for a, _ in split]),
            "earlier": np.stack([b for _, b in split])}


def _capturing(methods: dict[str, MethodFactory], store: dict[str, Any]
               ) -> dict[str, MethodFactory]:
    """Factories that also keep the learner they build (to read FT's fit records and
    ACIL-REG's lambda after the run)."""
    def wrap(name: str, make: MethodFactory) -> MethodFactory:
        def build(d: int, c: tuple[int, ...], s: int) -> Any:
            store[name] = make(d, c, s)
            return store[name]
        return build
    return {k: wrap(k, v) for k, v in methods.items()}


def run_cell(tasks: list[Task], classes: tuple[int, ...], methods: dict[str, MethodFactory],
             seed: int, log: Callable[[str], None] | None = None, eval_every: int = 1
             ) -> dict[str, Any]:
    """One (protocol, backbone, seed) run, evaluated after every ``eval_every``-th session and
    the last (1: every session, the curves; 0: the last only)."""
    last = len(tasks) - 1
    steps = sorted({t for t in range(len(tasks)) if eval_every > 0 and (t + 1) % eval_every == 0}
                   | {last})
    learners: dict[str, Any] = {}
    res = run_protocol(tasks, classes, _capturing(methods, learners), seed=seed, log=log,
                       eval_at=steps)
    out: dict[str, Any] = {"new_class_fraction": new_class_fraction(tasks).tolist(),
                           "methods": {}}
    for name, r in res.items():
        cur = session_curves(r, tasks)
        m: dict[str, Any] = {k: v.tolist() for k, v in cur.items()}
        m["macro_final"] = r.macro_acc[max(r.macro_acc)].tolist()
        m["fit_seconds"], m["eval_seconds"] = r.fit_seconds, r.eval_seconds
        learner = learners[name]
        if hasattr(learner, "net"):  # SGD baselines: how each task's training ended
            recs = learner.net.records
            m["epochs"] = [list(x.epochs) for x in recs]
            m["train_loss"] = [list(x.train_loss) for x in recs]
            m["converged"] = [list(x.converged) for x in recs]
        if hasattr(learner, "lambda_report"):
            m["expansion"] = learner.expansion
            m["lambda"] = learner.lambda_report()
        out["methods"][name] = m
    return out


# ---------------------------------------------------------------------- report


def _final(runs: list[dict[str, Any]], method: str, key: str) -> list[float]:
    """Final-session values of ``key`` over runs (seeds) x heads (Patterns)."""
    vals: list[float] = []
    for r in runs:
        m = r["methods"][method]
        vals.extend(m[key] if key == "macro_final" else m[key][-1])
    return vals


def summarise(cells: dict[str, dict[str, list[dict[str, Any]]]]
              ) -> dict[str, dict[str, dict[str, list[float]]]]:
    """protocol/backbone runs -> {protocol: {backbone: {method: {metric: values}}}} (the
    shape `table_markdown` reads, one level per protocol)."""
    out: dict[str, Any] = {}
    for key, runs in cells.items():
        proto, backbone = key.split("/")
        out.setdefault(proto, {})[backbone] = {
            m: {"avg_acc": _final(runs, m, "avg_acc"), "macro_acc": _final(runs, m, "macro_final"),
                "newest": _final(runs, m, "newest"), "earlier": _final(runs, m, "earlier")}
            for m in runs[0]["methods"]}
    return out


def _fit_line(runs: list[dict[str, Any]], method: str) -> str:
    ep = np.concatenate([np.ravel(r["methods"][method]["epochs"]) for r in runs])
    ok = np.concatenate([np.ravel(r["methods"][method]["converged"]) for r in runs])
    loss = np.concatenate([np.ravel(r["methods"][method]["train_loss"]) for r in runs])
    return (f"{method}: {ep.size} task x head fits, passes median {np.median(ep):.0f} "
            f"(min {ep.min()}, max {ep.max()}), {100 * ok.mean():.1f} % reached the loss, "
            f"largest final training loss {loss.max():.4f}")


def _lambda_table(cells: dict[str, list[dict[str, Any]]], patterns: Sequence[int]) -> str:
    lines = ["| protocol / backbone | E | " + " | ".join(f"Pattern {p}" for p in patterns)
             + " |", "|" + "---|" * (len(patterns) + 2)]
    for key, runs in cells.items():
        if "ACIL-REG" not in runs[0]["methods"]:
            continue
        rep = [r["methods"]["ACIL-REG"] for r in runs]
        cols = []
        for h in range(len(patterns)):
            rel = [x["lambda"][h]["relative"] for x in rep]
            edge = any(x["lambda"][h]["at_edge"] for x in rep)
            cols.append(" / ".join(f"{v:.2g}" for v in rel) + (" (grid edge)" if edge else ""))
        lines.append(f"| {key} | {rep[0]['expansion']} | " + " | ".join(cols) + " |")
    return "\n".join(lines)


def report_markdown(cells: dict[str, list[dict[str, Any]]], args: dict[str, Any],
                    command: str, wall: float, prov: str) -> str:
    summ = summarise(cells)
    pats = args["patterns"]
    every = int(args.get("eval_every", 1))
    evaluated = ("Evaluated after every session." if every == 1 else
                 "Evaluated after the last session only." if every <= 0 else
                 f"Evaluated after every {every}-th session and the last.")
    runs_note = (f"mean ± sd over the {len(pats)} S2 Patterns"
                 + (f" × {len(args['seeds'])} seeds" if len(args["seeds"]) > 1 else ""))
    parts = [
        "# DSI learners where forgetting can show (generated; do not edit by hand)\n",
        f"Command: `{command}`\n",
        f"Simulated world (world seed {args['world_seed']}; the columns are simulated "
        "backbones, not datasets — no real NCLT images, and no Oxford RobotCar or MCD data at "
        f"all). {args['sessions']} training sessions, {args['train_per_session']} train / "
        f"{args['test_per_session']} test frames per session, descriptors "
        f"{args['descriptor_dim']}-d, S2 Patterns {pats}, experiment seeds {args['seeds']}. "
        "FT and Replay: SGD to convergence on every task (stop when the mean training "
        f"cross-entropy is <= {args['until_loss']}, at most {args['max_epochs']} passes); "
        f"ACIL: gamma = 1; ACIL-REG: buffer E = {args['expansion']} > D = "
        f"{args['descriptor_dim']}, lambda by GCV per Pattern. " + evaluated
        + f" Wall time {wall:.0f} s on one thread (shared machine); code at {prov}.\n",
    ]
    for proto in PROTOCOLS:
        if proto not in summ:
            continue
        s = summ[proto]
        ncf = [np.asarray(r["new_class_fraction"]) for k, rs in cells.items()
               if k.startswith(proto + "/") for r in rs[:1]][0]
        later = ncf[1:].mean(axis=0) if ncf.shape[0] > 1 else ncf[0]
        parts += [
            f"## {PROTOCOL_TITLE[proto]}\n",
            f"{ncf.shape[0]} learning tasks; share of a task's training classes that no "
            "earlier task trained, mean over tasks 2.., per Pattern: "
            + ", ".join(f"{v:.2f}" for v in later) + ".\n",
            f"### Average accuracy (%) after the final session, {runs_note}\n",
            table_markdown(s, "avg_acc", BACKBONE_LABEL) + "\n",
            f"### Accuracy (%) on the newest task's test sets after the final session "
            f"(plasticity), {runs_note}\n",
            table_markdown(s, "newest", BACKBONE_LABEL) + "\n",
            f"### Accuracy (%) on the earlier tasks' test sets after the final session "
            f"(stability), {runs_note}\n",
            table_markdown(s, "earlier", BACKBONE_LABEL) + "\n",
            f"### Macro accuracy (%) after the final session, {runs_note}\n",
            table_markdown(s, "macro_acc", BACKBONE_LABEL) + "\n",
        ]
    parts.append("## How the SGD baselines' training ended (every task, every head)\n")
    for proto in PROTOCOLS:
        runs = [r for k, rs in cells.items() if k.startswith(proto + "/") for r in rs]
        for m in ("FT", "Replay"):
            if runs and m in runs[0]["methods"]:
                parts.append(f"- {proto}-incremental, " + _fit_line(runs, m))
    parts += ["\n## ACIL-REG: lambda chosen by GCV after the final session\n",
              "lambda relative to trace(R)/E (grid 1e-6..10, 29 log steps), per Pattern; "
              "one value per seed.\n", _lambda_table(cells, pats) + "\n",
              "Per-session curves: [session_curves.png](session_curves.png).\n"]
    return "\n".join(parts)


def plot_curves(cells: dict[str, list[dict[str, Any]]], path: Path,
                backbones: Sequence[str]) -> None:
    """Rows = protocols, columns = backbones: average accuracy after every session per method
    (mean over Patterns and seeds); dashed: FT's and Replay's accuracy on the newest task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    protos = [p for p in PROTOCOLS if any(k.startswith(p + "/") for k in cells)]
    fig, axes = plt.subplots(len(protos), len(backbones), figsize=(4.2 * len(backbones),
                             3.4 * len(protos)), squeeze=False, sharey=True)
    colours = {"FT": "tab:red", "Replay": "tab:orange", "ACIL": "tab:blue",
               "ACIL-REG": "tab:green"}
    for i, proto in enumerate(protos):
        for j, b in enumerate(backbones):
            ax, runs = axes[i][j], cells[f"{proto}/{b}"]
            for m in METHOD_ORDER:
                if m not in runs[0]["methods"]:
                    continue
                x = np.asarray(runs[0]["methods"][m]["session"])
                y = 100 * np.mean([np.asarray(r["methods"][m]["avg_acc"]) for r in runs],
                                  axis=(0, 2))
                ax.plot(x, y, color=colours[m], label=f"{m} average")
                if m in ("FT", "Replay"):
                    yn = 100 * np.mean([np.asarray(r["methods"][m]["newest"]) for r in runs],
                                       axis=(0, 2))
                    ax.plot(x, yn, color=colours[m], ls="--", lw=1, label=f"{m} newest task")
            ax.set_title(f"{proto}-incremental, {BACKBONE_LABEL[b]}", fontsize=9)
            ax.set_xlabel("session")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("accuracy (%)")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle("DSI learners on the simulated world, evaluated after every session", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backbones", nargs="+", default=list(BACKBONE_LABEL), choices=BACKBONE_LABEL)
    p.add_argument("--protocols", nargs="+", default=list(PROTOCOLS), choices=PROTOCOLS)
    p.add_argument("--patterns", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    p.add_argument("--sessions", type=int, default=25)
    p.add_argument("--districts", type=int, default=5, help="class-incremental tasks")
    p.add_argument("--train-per-session", type=int, default=200)
    p.add_argument("--test-per-session", type=int, default=80)
    p.add_argument("--descriptor-dim", type=int, default=1024,
                   help="D of the simulated descriptors (the paper: 4,096; see docs/dsi.md)")
    p.add_argument("--expansion", type=int, default=None, help="ACIL-REG's E (default 2 D)")
    p.add_argument("--buffer-size", type=int, default=500)
    p.add_argument("--until-loss", type=float, default=0.01)
    p.add_argument("--max-epochs", type=int, default=300)
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--eval-every", type=int, default=1,
                   help="evaluate after every k-th session and the last (0: the last only)")
    p.add_argument("--world-seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    a.expansion = a.expansion or 2 * a.descriptor_dim
    if a.expansion <= 0 or a.descriptor_dim < 16:
        p.error("--expansion must be positive and --descriptor-dim >= 16")

    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(1)  # numpy's BLAS on one thread too: the machine is shared
    from bus_sim.world import World, WorldConfig

    from .acil import ACIL
    from .acil_reg import ACILReg
    from .ft import FineTune
    from .replay import Replay
    from .sgd import SGDConfig

    cfg = SGDConfig(until_loss=a.until_loss, max_epochs=a.max_epochs)
    methods: dict[str, MethodFactory] = {
        "FT": lambda d, c, s: FineTune(d, c, seed=s, cfg=cfg),
        "Replay": lambda d, c, s: Replay(d, c, seed=s, buffer_size=a.buffer_size, cfg=cfg),
        "ACIL": lambda d, c, s: ACIL(d, c, form="closed"),
        "ACIL-REG": lambda d, c, s: ACILReg(d, c, seed=s, expansion=a.expansion),
    }
    world = World(WorldConfig(descriptor_dim=a.descriptor_dim), seed=a.world_seed)
    prov, t_start = provenance(), time.perf_counter()
    cells: dict[str, list[dict[str, Any]]] = {}
    for b in a.backbones:
        for proto in a.protocols:
            for seed in a.seeds:
                t0 = time.perf_counter()
                build = class_incremental_tasks if proto == "class" else world_tasks
                extra = {"districts": a.districts} if proto == "class" else {}
                tasks, classes = build(world, b, patterns=a.patterns, sessions=a.sessions,
                                       train_per_session=a.train_per_session,
                                       test_per_session=a.test_per_session, seed=seed, **extra)
                print(f"{proto}/{b} seed {seed}: {len(tasks)} sessions, data "
                      f"{time.perf_counter() - t0:.1f} s", flush=True)
                cell = run_cell(tasks, classes, methods, seed, eval_every=a.eval_every)
                cells.setdefault(f"{proto}/{b}", []).append(cell)
                print("  final avg acc " + ", ".join(
                    f"{m} {100 * np.mean(v['avg_acc'][-1]):.1f}" for m, v in
                    cell["methods"].items()) + "; newest task " + ", ".join(
                    f"{m} {100 * np.mean(v['newest'][-1]):.1f}" for m, v in
                    cell["methods"].items()) + f"  ({time.perf_counter() - t0:.0f} s)",
                    flush=True)
    wall = time.perf_counter() - t_start
    args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
    command = "python -m agents.learning.analytic.class_incremental " + " ".join(
        sys.argv[1:] if argv is None else argv)
    md = report_markdown(cells, args, command, wall, prov)
    print(md)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "class_incremental.md").write_text(md)
        (a.out / "class_incremental.json").write_text(json.dumps(
            {"args": args, "provenance": prov, "wall_seconds": wall, "cells": cells}, indent=1))
        plot_curves(cells, a.out / "session_curves.png", a.backbones)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
