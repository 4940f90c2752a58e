"""The DSI table's report: table.md and table.json from the study's fleet and in-process runs."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.learning.analytic.class_incremental import BACKBONE_LABEL
from agents.learning.analytic.experiment import table_markdown
from fleet.run.results import code_commit

TITLE = {"acil": "ACIL", "acil-reg": "ACIL-REG"}


def _json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def collect(runs: Path, fleets: list[tuple[str, str, dict[str, Any]]],
            sgd: list[tuple[str, int, str]]) -> dict[str, Any]:
    """Every finished run's numbers: table runs (fleet and in-process check), tau runs, SGD."""
    table, tau, sgd_out, commits, missing = [], [], [], set(), []
    for name, _text, what in fleets:
        res = _json(runs / name / "results.json")
        if res is None or res.get("status") != "ok":
            missing.append(name)
            continue
        commits.add(str(res.get("commit", "unknown")))
        d = res["dsi"]
        row = {**what, "name": name, "fleet_w_rel_diff": d["w_max_rel_diff"],
               "fleet_w_equal": d["w_equal"], "pooled_count": d["pooled_count"],
               "admitted_count": d["admitted_count"],
               "samples": sum(s["samples"] for s in d["sessions"]),
               "fleet_accuracy": d["fleet_accuracy"],
               "fleet_macro_accuracy": d["fleet_macro_accuracy"],
               "fleet_seconds": d["fleet_seconds"], "wall_seconds": res.get("wall_seconds")}
        if what["kind"] == "table":
            check = _json(runs / name / "check.json")
            if check is None:
                missing.append(name)
                continue
            row["check"] = check
            table.append(row)
        else:
            tau.append(row)
    for name, seed, backbone in sgd:
        cell = _json(runs / name / "sgd.json")
        if cell is None:
            missing.append(name)
            continue
        sgd_out.append({"name": name, "seed": seed, "backbone": backbone, "cell": cell})
    return {"table": table, "tau": tau, "sgd": sgd_out, "commits": sorted(commits),
            "missing": missing}


def summary(data: dict[str, Any], backbones: list[str]) -> dict[str, dict[str, Any]]:
    """{backbone: {method: {avg_acc, macro_acc: final values over Patterns x seeds}}}: FT and
    Replay from the in-process runs, ACIL and ACIL-REG from the fleet's W."""
    out: dict[str, dict[str, Any]] = {b: {} for b in backbones}
    for r in data["sgd"]:
        for m in ("FT", "Replay"):
            v = r["cell"]["methods"][m]
            cell = out[r["backbone"]].setdefault(m, {"avg_acc": [], "macro_acc": []})
            cell["avg_acc"] += v["avg_acc"][-1]
            cell["macro_acc"] += v["macro_final"]
    for r in data["table"]:
        last = r["check"]["curve"][-1]
        cell = out[r["backbone"]].setdefault(TITLE[r["learner"]], {"avg_acc": [], "macro_acc": []})
        cell["avg_acc"].append(last["avg_acc"])
        cell["macro_acc"].append(last["macro_acc"])
    return {b: v for b, v in out.items() if v}


def _checks(data: dict[str, Any]) -> list[str]:
    lines = ["| learner | fleet runs | W of the fleet vs in-process W, max rel. diff | "
             "accuracy fleet − in-process, max abs | fleet W vs centralised W (fleet's own "
             "check), max rel. diff | samples in W = in-process |",
             "|---|---|---|---|---|---|"]
    for learner, title in TITLE.items():
        rows = [r for r in data["table"] if r["learner"] == learner]
        if not rows:
            continue
        pts = [p for r in rows for p in r["check"]["curve"] if "w_rel_diff" in p]
        acc = max(max(abs(p["avg_acc"] - p["in_process_avg_acc"]),
                      abs(p["macro_acc"] - p["in_process_macro_acc"])) for p in pts)
        lines.append(f"| {title} | {len(rows)} | {max(p['w_rel_diff'] for p in pts):.2g} "
                     f"({len(pts)} W checked) | {acc:.2g} | "
                     f"{max(r['fleet_w_rel_diff'] for r in rows):.2g} | "
                     f"{all(p['count'] == p['in_process_count'] for p in pts)} |")
    return lines


def _curve(data: dict[str, Any], s: dict[str, Any]) -> list[str]:
    marks = sorted({1, *range(5, s["sessions"] + 1, 5), s["sessions"]})
    lines = ["| learner | " + " | ".join(f"after {t}" for t in marks) + " |",
             "|" + "---|" * (len(marks) + 1)]
    for learner, title in TITLE.items():
        rows = [r for r in data["table"] if r["learner"] == learner]
        if not rows:
            continue
        cells = []
        for t in marks:
            v = [p["avg_acc"] for r in rows for p in r["check"]["curve"] if p["session"] == t]
            cells.append(f"{100 * np.mean(v):.1f}" if v else "—")
        lines.append(f"| {title} (fleet) | " + " | ".join(cells) + " |")
    return lines


def _mean_sd(v: np.ndarray) -> str:
    return f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if v.size > 1 else f"{v.mean():.1f}"


def _tau(data: dict[str, Any]) -> list[str]:
    lines = ["| labels | τ | admitted fraction | accuracy (%) | macro accuracy (%) | "
             "fleet W = centralised W | runs (seeds) |", "|---|---|---|---|---|---|---|"]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in data["tau"]:
        t = r["tau"]
        key = ("ground truth (grid classes)", "—") if t is None else (
            "CCL teachers", "∞ (no filter)" if np.isinf(t) else f"{t:g}")
        groups.setdefault(key, []).append(r)

    def order(k: tuple[str, str]) -> float:
        return (-1.0 if k[1] == "—" else np.inf if k[1].startswith("∞") else float(k[1]))

    for key in sorted(groups, key=order):
        rs = groups[key]
        frac = [r["admitted_count"] / max(r["samples"], 1) for r in rs]
        acc = 100 * np.array([r["fleet_accuracy"] for r in rs])
        mac = 100 * np.array([r["fleet_macro_accuracy"] for r in rs])
        lines.append(f"| {key[0]} | {key[1]} | {np.mean(frac):.3f} | {_mean_sd(acc)} | "
                     f"{_mean_sd(mac)} | "
                     f"{all(r['fleet_w_equal'] for r in rs)} "
                     f"(max {max(r['fleet_w_rel_diff'] for r in rs):.2g}) | "
                     f"{len(rs)} ({', '.join(str(r['seed']) for r in rs)}) |")
    return lines


def _sweep(data: dict[str, Any]) -> list[str]:
    lines = ["| backbone | buffer (samples) | share of all training frames | average accuracy "
             "(%) | macro (%) | earlier tasks (%) | newest task (%) |",
             "|---|---|---|---|---|---|---|"]
    by: dict[tuple[str, int], list[tuple[dict[str, Any], int]]] = {}
    for r in data["sgd"]:
        c = r["cell"]
        for m, size in c["buffers"].items():
            if len(c["buffers"]) > 1:
                by.setdefault((r["backbone"], size), []).append((c["methods"][m],
                                                                 c["train_frames"]))
    for (b, size) in sorted(by):
        ms = by[(b, size)]

        def stat(key: str, ms: list = ms) -> str:
            v = 100 * np.array([x for m, _ in ms for x in
                                (m[key][-1] if key != "macro_final" else m[key])])
            return _mean_sd(v[np.isfinite(v)])

        share = np.mean([size / n for _, n in ms])
        lines.append(f"| {BACKBONE_LABEL.get(b, b)} | {size}{' (the row)' if size == 500 else ''}"
                     f" | {share:.3f} | {stat('avg_acc')} | {stat('macro_final')} | "
                     f"{stat('earlier')} | {stat('newest')} |")
    return lines


def _lambda(data: dict[str, Any]) -> str:
    rel = [x["relative"] for r in data["table"] if r["learner"] == "acil-reg"
           for x in r["check"].get("lambda", [])]
    edge = sum(x["at_edge"] for r in data["table"] if r["learner"] == "acil-reg"
               for x in r["check"].get("lambda", []))
    if not rel:
        return ""
    return (f"ACIL-REG's λ by GCV after the final session, relative to trace(R)/E: "
            f"{min(rel):.2g}–{max(rel):.2g} over {len(rel)} runs, {edge} at the grid's edge.")


def write_report(runs: Path, fleets: list[tuple[str, str, dict[str, Any]]],
                 sgd: list[tuple[str, int, str]], s: dict[str, Any], out: Path, *,
                 command: str, backbones: list[str]) -> list[Path]:
    data = collect(runs, fleets, sgd)
    summ = summary(data, backbones)
    seeds = sorted({r["seed"] for r in data["table"]} | {r["seed"] for r in data["sgd"]})
    commits = data["commits"] or [code_commit()]
    proto = (f"class-incremental (the campus cut into {s['districts']} districts, the "
             "sessions dealt to them in date order, a session keeps its district's frames)"
             if s["protocol"] == "class" else "domain-incremental (every session drives the "
             "whole campus)")
    parts = [
        "# The DSI table through the fleet (generated; do not edit by hand)\n",
        f"Command: `{command}`  \nDate: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
        f"  \nCode: commit {', '.join(commits)} (the commit the fleet runs state; the "
        f"report was written at {code_commit()})\n",
        "The world is simulated (docs/world.md): the columns are simulated backbones, not "
        "datasets; no real NCLT images, no Oxford RobotCar or MCD data.\n",
        f"Protocol: {proto}; {s['sessions']} sessions, {s['train_per_session']} train / "
        f"{s['test_per_session']} test frames per session, descriptors {s['dim']}-d, world "
        f"seeds {seeds} (each seed is the world and the session cut). **ACIL and ACIL-REG "
        f"come from `fleet up` runs**: {s['nodes']} DSI node processes observe the sessions "
        "in date order and publish their (R, Q) statistics, the aggregator serves W (learner "
        f"`acil`: γ = 1; `acil-reg`: statistics of the buffer layer ReLU(xB), E = "
        f"{s['expansion']}, λ by GCV), and its W after every session is evaluated on the test "
        "sets of all sessions so far; one run per S2 Pattern (min_class_count = 1: every "
        "sample enters its own session's statistics). **FT and Replay are SGD baselines, "
        "run in-process** (SGD to convergence, one model per Pattern head). Cells: mean ± sd "
        "over S2 Patterns × world seeds.\n",
        "## Average accuracy (%) after the final session\n",
        table_markdown(summ, "avg_acc", BACKBONE_LABEL) if summ else "(no finished runs)",
        "\n## Macro accuracy (%) after the final session\n",
        table_markdown(summ, "macro_acc", BACKBONE_LABEL) if summ else "(no finished runs)",
        "\n## The fleet's numbers are the in-process numbers\n",
        "On every table run's worker, right after the fleet, the same protocol ran in-process "
        f"(acil.ACIL / acil_reg.ACILReg, the same data and buffer seed); after every "
        f"{s['check_every']}-th session and the last, the fleet's W against the in-process "
        "W and the accuracy of each:\n",
        *_checks(data),
        "\n" + _lambda(data) + "\n",
        "## Average accuracy (%) of the fleet's W after session t (mean over Patterns × seeds)\n",
        *_curve(data, s),
        "\n## The τ rows: labels from the CCL teachers through the entropy filter H(P) < τ\n",
        "`fleet up` with `labels = \"ccl_teacher\"` (node k's frames labelled only by the class "
        "probability maps of CCL teacher 1 + k mod 3 of scenario 0, grid classes) and, beside "
        "them, `labels = \"grid_truth\"` (one-hot ground truth in the same class space); "
        "learner `acil`, the same protocol; accuracy of the fleet's final W on every node's "
        "test frames against the true grid class (the teachers know only their 10 classes "
        "each, which caps it).\n",
        *_tau(data),
        "\n## Replay's buffer (in-process, SGD)\n",
        "Replay with each buffer size from the same initialisation as the Replay row "
        "(common random numbers: only the buffer differs); mean ± sd over S2 Patterns × "
        "seeds; the paper's Replay is 42.1 %.\n",
        *_sweep(data),
    ]
    if data["missing"]:
        parts.append(f"\nNot finished (left out above): {', '.join(data['missing'])}\n")
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "table.md", out / "table.json"
    md.write_text("\n".join(parts) + "\n")
    js.write_text(json.dumps({"command": command, "settings": s, "summary": summ, **data},
                             indent=1))
    return [md, js]
