"""The entropy filter H(P) < tau against tau, with the CCL teachers as the black boxes.

    python -m agents.learning.analytic.tau_sweep --out docs/results/dsi [--dim 4096]
        [--taus 0.1 0.2 ...] [--nodes 5]

Each DSI node's frames are labelled by its CCL teacher (node k asks teacher 1 + k mod 3 of CCL
scenario 0, the MLP a TeacherRobot trains on K = 10 classes of its session, Sec. V-A), which
answers only with class probability maps over the grid classes; a frame is admitted if
H(P) < tau (Appendix A). For every tau this computes, in-process, exactly the W the fleet
computes (fleet_data.reference: each node's units, teacher, filter and hold-back, pooled;
the fleet reproduces it to rounding, tested and shown by `fleet up
scenarios/dsi_ccl_teacher.toml`), and reports the admitted fraction, how often the teacher's
argmax is the true class among the admitted frames, and the accuracy of W on every unit's
test frames. Writes tau.md and tau.json to --out.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from agents.dsi_config import DsiConfig
from bus_sim.world import World, WorldConfig

from .fleet_data import evaluate, reference, session_data
from .labels import entropy
from .teachers import ccl_teacher_id, labeller

TAUS = [0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0]


def teacher_quality(world: World, d: DsiConfig, seed: int, cfg: object) -> dict[str, object]:
    """Per frame of every unit: the teacher's entropy and whether its argmax is right."""
    H, right, known = [], [], []
    assignment = d.assignment()
    for u, k in sorted(assignment.items()):
        i, shard = d.unit(u)
        data = session_data(world, i, world.training_dates[i], d, seed, shard)
        t = labeller(world, d, seed, k, cfg)
        assert t is not None and data.train_frames is not None
        assert data.descriptors_train is not None
        P = t.probs(data.date, data.train_frames, data.descriptors_train)
        H.append(entropy(P))
        right.append(P.argmax(axis=1) == data.y_train)
        known.append(np.isin(data.y_train, t.state.classes))  # type: ignore[attr-defined]
    return {"H": np.concatenate(H), "right": np.concatenate(right),
            "known": np.concatenate(known)}


def main(argv: list[str] | None = None) -> int:
    from agents.learning.ccl.config import ExperimentConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--dim", type=int, default=4096)
    ap.add_argument("--nodes", type=int, default=5)
    ap.add_argument("--taus", type=float, nargs="+", default=TAUS)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    world = World(WorldConfig(descriptor_dim=args.dim), seed=args.seed)
    cfg = ExperimentConfig()  # the paper's CCL teachers (Sec. V-A): K = 10, MLP 4,096 hidden
    units = list(range(25))
    rows = []
    base = DsiConfig(nodes=args.nodes, labels="ccl_teacher")
    q = teacher_quality(world, base, args.seed, cfg)
    frames = int(q["H"].size)  # type: ignore[union-attr]
    for tau in [*sorted(args.taus), None]:
        d = base.model_copy(update={"tau": tau})
        ref = reference(world, d, args.seed, units, ccl_cfg=cfg)
        W = ref.pooled.solve(d.lam)
        acc = evaluate(W, ref.tests)
        keep = q["H"] < (tau if tau is not None else math.inf)  # type: ignore[operator]
        rows.append({
            "tau": tau, "admitted": int(ref.admitted.count), "released": int(ref.pooled.count),
            "admitted_fraction": ref.admitted.count / frames,
            "teacher_right_admitted": float(q["right"][keep].mean()) if keep.any() else 0.0,
            "teacher_known_admitted": float(q["known"][keep].mean()) if keep.any() else 0.0,
            "accuracy": acc["accuracy"],
            "macro_accuracy": float(np.mean([acc["class_correct"][c] / acc["class_total"][c]
                                             for c in acc["class_total"]])),
            "test_frames": acc["test_samples"]})
        print(f"tau {tau}: admitted {rows[-1]['admitted_fraction']:.3f}, teacher right "
              f"{rows[-1]['teacher_right_admitted']:.3f}, accuracy {acc['accuracy']:.4f}",
              flush=True)
    seconds = time.perf_counter() - t0
    known = sorted({int(c) for k in range(args.nodes) for c in  # type: ignore[attr-defined]
                    labeller(world, base, args.seed, k, cfg).state.classes})
    test_y = np.concatenate([t[1] for t in reference(world, base, args.seed, units,
                                                     ccl_cfg=cfg).tests])
    ceiling = float(np.isin(test_y, known).mean())
    out = {"dim": args.dim, "nodes": args.nodes, "classes": world.num_classes,
           "teachers": {str(ccl_teacher_id(k)): [int(c) for c in labeller(  # type: ignore
               world, base, args.seed, k, cfg).state.classes] for k in range(min(3, args.nodes))},
           "known_test_fraction": ceiling, "frames": frames, "rows": rows,
           "seconds": round(seconds, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "tau.json").write_text(json.dumps(out, indent=1))
    (args.out / "tau.md").write_text(table(out, args))
    print((args.out / "tau.md").read_text())
    return 0


def table(r: dict, args: argparse.Namespace) -> str:
    lines = [
        "# The entropy filter H(P) < τ with black-box CCL teachers (Appendix A)", "",
        f"Command: `python -m agents.learning.analytic.tau_sweep --out docs/results/dsi "
        f"--dim {args.dim} --nodes {args.nodes}` ({r['seconds']:.0f} s on one thread). "
        f"{args.nodes} DSI nodes share the 25 training sessions (200 train / 80 test frames "
        f"each, {r['dim']}-d NetVLAD-like descriptors); node k's frames are labelled only by "
        "the class probability maps of CCL teacher 1 + k mod 3 of scenario 0 (the MLP a "
        "TeacherRobot trains on K = 10 grid classes of its own session; classes "
        + ", ".join(f"teacher {t}: {c}" for t, c in r["teachers"].items())
        + f"). Classes: the {r['classes']} grid cells; the teachers together know "
        f"{r['known_test_fraction']:.1%} of the test frames' classes, the ceiling of any "
        "accuracy here. A frame is admitted if H(P) < τ; W = (R + λI)⁻¹Q over the admitted "
        "frames (less any still held back, `min_class_count` = 2), exactly as the fleet "
        "computes it; accuracy = argmax(xW) against the true grid class on all "
        f"{r['rows'][0]['test_frames']:,} test frames. The world is simulated.", "",
        "| τ | admitted fraction | released to the fleet | teacher's argmax right (admitted) "
        "| admitted frames of a class the teacher knows | accuracy | macro accuracy |",
        "|---|---|---|---|---|---|---|"]
    for row in r["rows"]:
        tau = "∞ (no filter)" if row["tau"] is None else f"{row['tau']:g}"
        lines.append(f"| {tau} | {row['admitted_fraction']:.3f} | {row['released']:,} | "
                     f"{row['teacher_right_admitted']:.3f} | {row['teacher_known_admitted']:.3f}"
                     f" | {row['accuracy']:.4f} | {row['macro_accuracy']:.4f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
