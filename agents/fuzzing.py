"""Fuzzing robots' endpoints in-process: mutated and random messages, typed errors, no state change.

Used by tests/unit/agents/test_fuzz_endpoints.py (a few thousand messages) and
benchmarks/bench_fuzz.py (10,000+ per run). Each message goes through the robot's real Bus
dispatch (`Bus._handle`), exactly as one received from Zenoh, and the reply must be a
well-formed envelope.
"""

from __future__ import annotations

import hashlib
import random
import time
from collections import Counter
from dataclasses import dataclass, field

import msgpack
import msgspec
import numpy as np

from agents.config import LearningConfig, RobotConfig
from agents.learning.mlp import state_digest
from bus_sim.inbox_bus import InboxBus
from protocol import PROTOCOL_VERSION, keys, pseudo
from protocol.envelope import decode
from protocol.messages import ERROR_CODES
from recordings.ledger import Ledger

RUN = "fuzz"
DSI_DIM = 16


def build_robot(role: str, tmp: str, *, max_bytes: int = 1 << 20):
    """A real teacher, student (narrow MLP) or DSI aggregator on an InboxBus, serving."""
    from agents.aggregator import AggregatorRobot
    from agents.dsi_config import DsiConfig
    from agents.student import StudentRobot
    from agents.teacher import TeacherRobot

    robot_id = {"teacher": "teacher1", "student": "student0", "aggregator": "aggregator"}[role]
    extra = {}
    if role == "aggregator":
        extra = dict(world={"descriptor_dim": DSI_DIM},
                     params={"dsi": DsiConfig(nodes=1).model_dump(mode="json"),
                             "peers": ["dsi0"], "aggregator": "aggregator"})
    cfg = RobotConfig(run=RUN, robot=robot_id, role=role, index=1 if role == "teacher" else 0,
                      hub="tcp/127.0.0.1:1", out_dir=tmp, seed=0,
                      session="2012-02-12" if role == "teacher" else "2012-01-08",
                      learning=LearningConfig(hidden=16), **extra)
    bus = InboxBus(RUN, robot_id, Ledger(robot_id, RUN, None), max_bytes=max_bytes)
    robot = {"teacher": TeacherRobot, "student": StudentRobot,
             "aggregator": AggregatorRobot}[role](cfg, bus)
    robot.setup()
    robot.register()
    return robot, bus


def state_hash(robot) -> str:  # noqa: ANN001
    """What a malformed message must never change: the model and what the robot knows."""
    h = hashlib.sha256()
    if hasattr(robot, "agg"):  # DSI aggregator: its total and what it has seen
        t = robot.agg.total
        h.update(str(t.count).encode())
        h.update(np.ascontiguousarray(t.R).tobytes())
        h.update(np.ascontiguousarray(t.Q).tobytes())
        h.update(repr(sorted(robot.seen.items())).encode())
    elif hasattr(robot, "state"):  # teacher
        s = robot.state
        h.update(state_digest(s.model).encode())
        h.update(s.classes.tobytes())
        h.update(s.replay_X.tobytes())
    else:
        s = robot.student
        h.update(state_digest(s.model).encode())
        h.update(s.known.tobytes())
    return h.hexdigest()


def plain(block: object) -> dict:
    """A typed block as the plain msgpack map the fuzzer mutates."""
    return msgspec.to_builtins(block, builtin_types=(bytes,))


def _env(kind: str, body: object, *, dst: str, v: int = PROTOCOL_VERSION, run: str = RUN):
    return [v, kind, run, "fuzzer", dst, 0, 1, time.time_ns(), body]


def _stats_seeds(dst: str) -> list[list]:
    """Valid statistics messages (raw and dense) of a small DSI node."""
    from agents.learning.analytic import DsiNode
    from bus_sim.world import World, WorldConfig
    from protocol import dsi

    classes = World(WorldConfig(descriptor_dim=DSI_DIM), seed=0).s2_num_classes(1)
    rng = np.random.default_rng(0)
    out = []
    for n, allow_raw in ((3, True), (40, False)):
        node = DsiNode("dsi0", DSI_DIM, classes, allow_raw=allow_raw)
        node.observe_labels(rng.standard_normal((n, DSI_DIM)), rng.integers(0, classes, n))
        body = node.flush()
        body = msgspec.structs.replace(body, seq=body.seq + len(out))
        kind = dsi.STATS_RAW if isinstance(body, dsi.StatsRaw) else dsi.STATS_DENSE
        out.append(_env(kind, plain(body), dst=dst))
    return out


def seeds(dst: str) -> dict[str, list[list]]:
    """Valid messages per endpoint, the corpus the mutations start from."""
    if dst == "aggregator":
        return {keys.STATS: _stats_seeds(dst), keys.MODEL: [_env("model.query", {}, dst=dst)],
                keys.CONTROL: [_env("control.shutdown", {"reason": "x"}, dst=dst)]}
    P = np.full((2, 64), 1 / 64, np.float32)
    q = plain(pseudo.encode_queries(np.full((2, 64), 1 / 64, np.float32), num_classes=64,
                                    x_enc="f16"))
    khot = plain(pseudo.encode_pseudo(np.array([[1, 2], [3, 4]]), P, num_classes=64,
                                      x_enc="khot", p_enc="f16"))
    return {
        keys.CLASSES: [_env("classes.query", {}, dst=dst)],
        keys.CPM: [_env("cpm.query", {"queries": q, "p_enc": "f16", "p_k": 10}, dst=dst)],
        keys.PROGRAM: [_env("program.query", {"request": {"strategy": s, "n": 1, "seed": 1},
                                              "x_dense": "f16", "p_enc": "f16", "p_k": 10},
                            dst=dst) for s in ("rr", "us", "entropy", "replay", "mixup")],
        keys.CONTROL: [_env("control.evaluate", {"stage": 0, "strategy": "rr"}, dst=dst),
                       _env("control.encounter", {"teacher": "teacher1", "stage": 1,
                                                  "strategy": "rr", "n": 1}, dst=dst),
                       _env("program.pseudo", {"classes": [1, 3], "pseudo": {
                           "C": 64, "khot": khot, "dense": khot, "khot_counts": [1, 1],
                           "dense_counts": [0, 0]}}, dst=dst)],
    }


WEIRD = [None, True, -1, 0, 2**63, -(2**63), 1e308, float("nan"), float("inf"), "", "x" * 300,
         b"", b"\xff" * 64, [], [1, 2, 3], {}, {"a": 1}, [[[]]], 10**6]


def _weird(rng: random.Random) -> object:
    return rng.choice(WEIRD)


def _mutate_tree(v: object, rng: random.Random, depth: int = 0) -> object:
    if isinstance(v, dict) and v and rng.random() < 0.7:
        v = dict(v)
        k = rng.choice(list(v))
        action = rng.random()
        if action < 0.2:
            del v[k]
        elif action < 0.3:
            v["extra_" + str(rng.randrange(9))] = _weird(rng)
        else:
            v[k] = _mutate_tree(v[k], rng, depth + 1)
        return v
    if isinstance(v, list) and v and rng.random() < 0.7:
        v = list(v)
        i = rng.randrange(len(v))
        v[i] = _mutate_tree(v[i], rng, depth + 1)
        return v
    if isinstance(v, bytes) and v and rng.random() < 0.6:
        b = bytearray(v)
        choice = rng.random()
        if choice < 0.3:
            return bytes(b[: rng.randrange(len(b))])  # truncated block
        if choice < 0.6:  # NaN / Inf float16 patterns
            for _ in range(rng.randint(1, 4)):
                j = rng.randrange(max(1, len(b) - 1))
                b[j:j + 2] = rng.choice([b"\x00\x7e", b"\x00\x7c", b"\x00\xfc"])
            return bytes(b)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if isinstance(v, int) and not isinstance(v, bool) and rng.random() < 0.5:
        picks = [v + 1, v - 1, -v, v * 1000, 2**40, -(2**31)]
        return rng.choice([x for x in picks if -(2**63) <= x < 2**64])  # msgpack's range
    return _weird(rng)


@dataclass
class FuzzReport:
    sent: int = 0
    by_mutation: Counter = field(default_factory=Counter)
    by_reply: Counter = field(default_factory=Counter)
    state_changes: int = 0
    bad_replies: int = 0


def fuzz(robot, bus: InboxBus, count: int, *, seed: int = 0) -> FuzzReport:  # noqa: ANN001
    """Send `count` mutated or random messages to every endpoint the robot serves."""
    rng = random.Random(seed)
    corpus = {ep: msgs for ep, msgs in seeds(bus.robot).items() if ep in bus.served_endpoints()}
    rep = FuzzReport()
    before = state_hash(robot)
    for _ in range(count):
        ep = rng.choice(sorted(corpus))
        base = rng.choice(corpus[ep])
        r = rng.random()
        if r < 0.10:
            name, payload = "random_bytes", rng.randbytes(rng.randrange(0, 200))
        elif r < 0.20:
            raw = msgpack.packb(base)
            name, payload = "truncated", raw[: rng.randrange(len(raw))]
        elif r < 0.27:
            raw = bytearray(msgpack.packb(base))
            for _ in range(rng.randint(1, 5)):
                raw[rng.randrange(len(raw))] = rng.randrange(256)
            name, payload = "byte_flips", bytes(raw)
        elif r < 0.32:  # a header claiming a huge array/bin that is not there
            name = "huge_length"
            payload = rng.choice([b"\xdd\xff\xff\xff\xff", b"\xc6\xff\xff\xff\xf0abc",
                                  b"\x99\x01\xdb\x7f\xff\xff\xff"])
        elif r < 0.36:
            name, payload = "oversized", b"\x99" + b"\x00" * (bus.max_bytes + 1)
        elif r < 0.42:
            env = list(base)
            env[0] = rng.choice([0, 2, 99, "1", None])
            name, payload = "wrong_version", msgpack.packb(env)
        elif r < 0.48:
            env = list(base)
            env[2] = rng.choice(["other-run", "", "fuzz/../x", 7])
            name, payload = "wrong_run", msgpack.packb(env)
        elif r < 0.52:
            env = list(base)
            env[1] = rng.choice(["weights.dump", "model.get", "", "control.encounterX"])
            name, payload = "unknown_kind", msgpack.packb(env)
        elif r < 0.80:  # the body: wrong types, missing/extra fields, NaN and cut blocks
            env = list(base)
            env[8] = _mutate_tree(env[8], rng)
            name, payload = "mutated_fields", msgpack.packb(env)
        else:  # anywhere in the envelope
            name, payload = "mutated_fields", msgpack.packb(_mutate_tree(list(base), rng))
        rep.sent += 1
        rep.by_mutation[name] += 1
        reply = bus.deliver(ep, payload)
        try:
            env, body = decode(reply, max_bytes=len(reply))
        except Exception:  # noqa: BLE001 - a reply that is not our envelope is a defect
            rep.bad_replies += 1
            continue
        code = getattr(body, "code", None)
        if env.kind == "error" and code not in ERROR_CODES:
            rep.bad_replies += 1
        rep.by_reply[f"error:{code}" if env.kind == "error" else env.kind] += 1
        if env.kind == "error":
            # A refused message must leave the robot exactly as it was (a mutation that
            # happens to produce a valid request may change it, as any valid request may).
            now = state_hash(robot)
            if now != before:
                rep.state_changes += 1
                before = now
        else:
            before = state_hash(robot)  # a valid request may change state legitimately
        if getattr(robot, "_stop", False):
            robot._stop = False  # a valid shutdown was fuzzed in: keep serving
    return rep
