"""DSI experiment engine (Appendix A, Sec. IV): sessions as tasks in date order, per-method
average and macro accuracy over the test sets of all sessions so far.

``run_protocol`` takes the data (a list of ``Task``), so it runs on synthetic data in tests and
on the simulated world here: ``python -m agents.learning.analytic.experiment --help``.
Everything follows from ``seed``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.learning.analytic.splits import (
    cut_region_session,
    cut_session,
    district_frames,
)
from agents.learning.metrics import macro_accuracy

from .acil import ACIL
from .acil_reg import ACILReg
from .learner import Learner, check_classes
from .sgd import SGDConfig

BACKBONES = ("netvlad", "anyloc", "mixvpr")
METHOD_ORDER = ("FT", "Replay", "ACIL", "ACIL-REG")


@dataclass(frozen=True)
class Task:
    """One session: train and test features with labels int64 [n, H] (one column per head).
    ``task_id``: the learning task the session belongs to (class-incremental protocol: its
    district); None means the session is its own task."""

    name: str
    X_train: np.ndarray
    y_train: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    task_id: int | None = None


@dataclass
class MethodResult:
    """Per evaluated step t: accuracy per (session <= t, head), average and macro per head."""

    name: str
    per_session: dict[int, np.ndarray] = field(default_factory=dict)  # [t+1, H]
    avg_acc: dict[int, np.ndarray] = field(default_factory=dict)  # [H]
    macro_acc: dict[int, np.ndarray] = field(default_factory=dict)  # [H]
    fit_seconds: float = 0.0
    eval_seconds: float = 0.0

    def final(self) -> tuple[np.ndarray, np.ndarray]:
        t = max(self.avg_acc)
        return self.avg_acc[t], self.macro_acc[t]


MethodFactory = Callable[[int, tuple[int, ...], int], Learner]


def default_methods(
    *, expansion: int | None = None, sgd: SGDConfig | None = None, buffer_size: int = 500
) -> dict[str, MethodFactory]:
    """The four methods of the paper's comparison, as factories (dim, classes, seed)."""
    from .ft import FineTune  # torch only when the SGD baselines are used
    from .replay import Replay

    cfg = sgd or SGDConfig()
    return {
        "FT": lambda d, c, s: FineTune(d, c, seed=s, cfg=cfg),
        "Replay": lambda d, c, s: Replay(d, c, seed=s, buffer_size=buffer_size, cfg=cfg),
        "ACIL": lambda d, c, s: ACIL(d, c, form="closed"),
        "ACIL-REG": lambda d, c, s: ACILReg(d, c, seed=s, expansion=expansion),
    }


def evaluate_at(predict: Callable[[np.ndarray], np.ndarray], tasks: Sequence[Task], t: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """After session t: accuracy per (session <= t, head) [t+1, H], average accuracy [H] (mean
    over those sessions) and macro accuracy [H] (per-class recall over the union of their test
    sets) of `predict` (class ids [n, H] or [n]) on the test sets of sessions 0..t."""
    seen = tasks[: t + 1]
    preds = [np.asarray(predict(s.X_test)).reshape(len(s.y_test), -1) for s in seen]
    acc = np.array([np.mean(p == s.y_test, axis=0) for p, s in zip(preds, seen, strict=True)])
    allp, ally = np.concatenate(preds), np.concatenate([s.y_test for s in seen])
    macro = np.array([macro_accuracy(allp[:, h], ally[:, h]) for h in range(ally.shape[1])])
    return acc, acc.mean(axis=0), macro


def run_protocol(
    tasks: Sequence[Task],
    classes: int | Sequence[int],
    methods: dict[str, MethodFactory],
    *,
    seed: int,
    eval_at: Sequence[int] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, MethodResult]:
    """Feed tasks in order to each method; evaluate after the sessions in ``eval_at``
    (0-based; default every session) on the test sets of all sessions seen so far."""
    cl = check_classes(classes)
    if not tasks:
        raise ValueError("run_protocol needs at least one task")
    dim = tasks[0].X_train.shape[1]
    steps = set(range(len(tasks))) if eval_at is None else {int(t) for t in eval_at}
    if not steps or min(steps) < 0 or max(steps) >= len(tasks):
        raise ValueError(f"eval_at must name sessions in 0..{len(tasks) - 1}, got {eval_at}")
    out: dict[str, MethodResult] = {}
    for k, (name, make) in enumerate(methods.items()):
        learner = make(dim, cl, int(np.random.SeedSequence([seed, k]).generate_state(1)[0]))
        res = MethodResult(name)
        for t, task in enumerate(tasks):
            t0 = time.perf_counter()
            learner.fit_task(task.X_train, task.y_train)
            res.fit_seconds += time.perf_counter() - t0
            if t not in steps:
                continue
            t0 = time.perf_counter()
            res.per_session[t], res.avg_acc[t], res.macro_acc[t] = evaluate_at(
                learner.predict, tasks, t)
            res.eval_seconds += time.perf_counter() - t0
            if log:
                log(
                    f"  {name:8s} after session {t + 1:2d}: "
                    f"avg acc {100 * res.avg_acc[t].mean():5.1f} %  "
                    f"macro {100 * res.macro_acc[t].mean():5.1f} %"
                )
        out[name] = res
    return out


# ---------------------------------------------------------------------- world adapter


def world_tasks(
    world: Any,
    backbone: str,
    *,
    patterns: Sequence[int] = (1, 2, 3, 4, 5),
    sessions: int | None = None,
    train_per_session: int = 200,
    test_per_session: int = 80,
    test_frac: float = 0.25,
    block: int = 30,
    seed: int = 0,
    districts: int | None = None,
    district_pattern: int = 1,
) -> tuple[list[Task], tuple[int, ...]]:
    """Tasks from a ``bus_sim.world.World``: its training sessions in date order, descriptors of
    ``backbone``, labels of the S2 Patterns as heads; frames subsampled per session.

    With ``districts`` the tasks are class-incremental: the campus is cut into ``districts``
    districts (groups of Pattern ``district_pattern``'s classes along the campus's long axis,
    `splits.group_classes_along_axis`); the training sessions in date order are dealt to the
    districts in consecutive runs (25 sessions, 5 districts: sessions 1-5 -> district 0, 6-10
    -> district 1, ...), and a session keeps only its frames inside its district, cut as
    without districts. Each district's first session brings classes no earlier task had (up
    to classes that straddle a border at finer Patterns); the later sessions of a district
    re-teach its classes under new conditions. Test sets follow the same rule, so "earlier
    sessions" are earlier districts' places."""
    dates = list(world.training_dates)[: sessions or None]
    if districts is not None and not 1 <= districts <= len(dates):
        raise ValueError(f"districts must be in 1..{len(dates)} (the sessions), got {districts}")
    classes = tuple(int(world.s2_num_classes(p)) for p in patterns)
    region = (None if districts is None
              else district_frames(world, dates, districts, district_pattern))
    cut: dict[str, Any] = dict(seed=seed, train_per_session=train_per_session,
                               test_per_session=test_per_session, test_frac=test_frac,
                               block=block)
    tasks = []
    for i, date in enumerate(dates):
        X = world.descriptors(date, backbone)
        y = np.stack([world.s2_labels(date, p) for p in patterns], axis=1).astype(np.int64)
        if region is None:
            district = None
            tr, te = cut_session(X.shape[0], i, **cut)
        else:
            district, keep = region[i]
            tr, te = cut_region_session(X.shape[0], i, keep, **cut)
            if tr.size == 0 or te.size == 0:
                raise ValueError(f"session {date} has no train or test frames in district "
                                 f"{district}")
        tasks.append(Task(date, X[tr].copy(), y[tr], X[te].copy(), y[te], task_id=district))
    return tasks, classes


def class_incremental_tasks(world: Any, backbone: str, *, districts: int = 5,
                            **kw: Any) -> tuple[list[Task], tuple[int, ...]]:
    """`world_tasks` cut into ``districts`` districts: the class-incremental protocol."""
    return world_tasks(world, backbone, districts=districts, **kw)


def new_class_fraction(tasks: Sequence[Task]) -> np.ndarray:
    """[tasks, H]: per learning task (consecutive sessions sharing a task_id; a session alone
    when task_id is None), the share of its training classes that no earlier task trained.
    1.0 everywhere is a purely class-incremental protocol; near 0 after the first task is a
    domain-incremental one."""
    runs: list[list[Task]] = []
    for i, t in enumerate(tasks):
        if i > 0 and t.task_id is not None and t.task_id == tasks[i - 1].task_id:
            runs[-1].append(t)
        else:
            runs.append([t])
    H = tasks[0].y_train.shape[1]
    seen: list[set[int]] = [set() for _ in range(H)]
    out = np.zeros((len(runs), H))
    for k, run in enumerate(runs):
        y = np.concatenate([t.y_train for t in run])
        for h in range(H):
            cl = set(np.unique(y[:, h]).tolist())
            out[k, h] = len(cl - seen[h]) / max(len(cl), 1)
            seen[h] |= cl
    return out


# ---------------------------------------------------------------------- report


def table_markdown(summary: dict[str, dict[str, dict[str, list[float]]]], metric: str,
                   labels: dict[str, str] | None = None) -> str:
    """Rows = methods, columns = backbones (headed by ``labels[b]`` if given); cells
    'mean ± sd' over the Patterns (or whatever runs the lists hold), in %."""
    backbones = list(summary)
    head = ("| Method | " + " | ".join((labels or {}).get(b, b) for b in backbones)
            + " | Average |")
    lines = [head, "|" + "---|" * (len(backbones) + 2)]
    for m in METHOD_ORDER:
        if m not in summary[backbones[0]]:
            continue
        cells, means = [], []
        for b in backbones:
            v = 100 * np.asarray(summary[b][m][metric])
            cells.append(f"{v.mean():.1f} ± {v.std(ddof=1) if v.size > 1 else 0.0:.1f}")
            means.append(v.mean())
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {np.mean(means):.1f} |")
    return "\n".join(lines)


def table_document(summary: dict[str, dict[str, dict[str, list[float]]]], *, title: str,
                   intro: str) -> str:
    """The learners' table.md: a title, an intro, then the average and the macro accuracy
    tables (`table_markdown`)."""
    return (f"# {title}\n\n{intro}\n\n"
            "## Average accuracy (%) after the final session, mean ± sd over the Patterns\n\n"
            + table_markdown(summary, "avg_acc")
            + "\n\n## Macro accuracy (%) after the final session, mean ± sd over the Patterns\n\n"
            + table_markdown(summary, "macro_acc") + "\n")


def provenance() -> str:
    """Git commit of the tree and whether the world's code differs from it (read-only git)."""
    import subprocess

    def git(*args: str) -> str:
        try:
            r = subprocess.run(["git", *args], capture_output=True, text=True, timeout=10)
            return r.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--", "bus_sim/world")
    return f"commit {head}" + (" with uncommitted changes in bus_sim/world" if dirty else "")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=BACKBONES)
    p.add_argument("--patterns", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    p.add_argument("--sessions", type=int, default=25, help="first N training sessions")
    p.add_argument("--train-per-session", type=int, default=200)
    p.add_argument("--test-per-session", type=int, default=80)
    p.add_argument("--expansion", type=int, default=None, help="ACIL-REG buffer width (default D)")
    p.add_argument("--buffer-size", type=int, default=500, help="Replay buffer (samples)")
    p.add_argument("--methods", nargs="+", default=list(METHOD_ORDER), choices=METHOD_ORDER)
    p.add_argument("--eval-every", type=int, default=0, help="0 = only after the final session")
    p.add_argument("--world-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="directory for table.md/results.json")
    a = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from bus_sim.world import World

    world = World(seed=a.world_seed)
    factories = {
        k: v
        for k, v in default_methods(expansion=a.expansion, buffer_size=a.buffer_size).items()
        if k in a.methods
    }
    summary: dict[str, dict[str, dict[str, list[float]]]] = {}
    detail: dict[str, Any] = {}
    t_start = time.perf_counter()
    prov = provenance()
    for b in a.backbones:
        t0 = time.perf_counter()
        tasks, classes = world_tasks(
            world,
            b,
            patterns=a.patterns,
            sessions=a.sessions,
            train_per_session=a.train_per_session,
            test_per_session=a.test_per_session,
            seed=a.seed,
        )
        print(
            f"{b}: {len(tasks)} sessions, classes per pattern {classes}, "
            f"data {time.perf_counter() - t0:.1f} s",
            flush=True,
        )
        last = len(tasks) - 1
        steps = (
            [last]
            if a.eval_every <= 0
            else sorted({t for t in range(len(tasks)) if (t + 1) % a.eval_every == 0} | {last})
        )
        res = run_protocol(
            tasks,
            classes,
            factories,
            seed=a.seed,
            eval_at=steps,
            log=lambda s: print(s, flush=True),
        )
        summary[b] = {
            m: {"avg_acc": r.final()[0].tolist(), "macro_acc": r.final()[1].tolist()}
            for m, r in res.items()
        }
        detail[b] = {
            m: {
                "fit_seconds": r.fit_seconds,
                "eval_seconds": r.eval_seconds,
                "curve_avg_acc": {t + 1: v.tolist() for t, v in r.avg_acc.items()},
                "per_session_final": r.per_session[last].tolist(),
            }
            for m, r in res.items()
        }
    elapsed = time.perf_counter() - t_start
    avg = table_markdown(summary, "avg_acc")
    mac = table_markdown(summary, "macro_acc")
    print("\nAverage accuracy (%) after the final session, mean ± sd over Patterns\n" + avg)
    print("\nMacro accuracy (%)\n" + mac + f"\n\nwall time {elapsed:.0f} s")
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()}
        (a.out / "results.json").write_text(
            json.dumps(
                {
                    "args": args,
                    "provenance": prov,
                    "summary": summary,
                    "detail": detail,
                    "wall_seconds": elapsed,
                },
                indent=1,
            )
        )
        cmd = "python -m agents.learning.analytic.experiment " + " ".join(
            sys.argv[1:] if argv is None else argv
        )
        (a.out / "table.md").write_text(table_document(
            summary, title="DSI learners on the simulated world (generated; do not edit by hand)",
            intro=f"Command: `{cmd}`\n\n"
            f"{len(a.patterns)} S2 Patterns x {a.sessions} sessions; {a.train_per_session} train / "
            f"{a.test_per_session} test frames per session; seed {a.seed}, world seed "
            f"{a.world_seed}; wall time {elapsed:.0f} s on one thread; code at {prov}."))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
