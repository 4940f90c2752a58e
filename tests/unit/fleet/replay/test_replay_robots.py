"""A golden replay passes through float noise but fails on a real change, naming the field.

Each test makes one deliberate change to the code the robots run (a learning hyper-parameter,
a wire encoding, a protocol field), replays the ccl_small golden recording robot by robot in
this process (fleet.replay.robots), and checks the verdict names what changed. The same
recording replays as equivalent under other torch kernels (tests/process/test_golden_replay.py).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from agents.config import LearningConfig
from fleet import scenario as scenario_mod
from fleet.replay.robots import replay_robots
from protocol import messages, pseudo
from recordings import replay
from recordings.golden import GOLDEN

GOLDEN_CCL = GOLDEN / "ccl_small.mcap"


def judge(tmp_path, robots: list[str]) -> replay.Verdict:
    rec = replay.load(GOLDEN_CCL)
    sc = scenario_mod.parse(rec.scenario_text)
    res = replay_robots(rec, sc, tmp_path / "replay", only=robots)
    assert res.robots == robots and not res.failures, res.failures
    recorded = [r for r in rec.messages if replay.envelope_src(r) in robots]
    return replay.compare(recorded, res.fresh())


def test_unchanged_code_replays_as_equivalent_or_identical(tmp_path):
    v = judge(tmp_path, ["teacher1"])
    assert v.verdict in (replay.IDENTICAL, replay.EQUIVALENT), v.summary()


def test_a_learning_hyper_parameter_change_is_caught(tmp_path, monkeypatch):
    original = LearningConfig.experiment_config

    def faster(self: LearningConfig):
        cfg = original(self)
        return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr=3e-3))

    monkeypatch.setattr(LearningConfig, "experiment_config", faster)
    v = judge(tmp_path, ["teacher1"])
    assert v.verdict == replay.DIVERGED, v.summary()
    d = v.divergence
    assert (d.src, d.reason) == ("teacher1", "numeric")
    assert d.field.startswith("body.pseudo.khot.p (value ")
    assert "tolerance" in d.replayed


REVERSED_BITS = np.array([int(f"{i:08b}"[::-1], 2) for i in range(256)], np.uint8)


def test_a_wire_encoding_change_is_caught(tmp_path, monkeypatch):
    packed = pseudo.pack_indices  # k-hot indices packed most significant bit first ...

    def lsb_first(idx: np.ndarray, num_classes: int) -> bytes:  # ... now least significant
        return REVERSED_BITS[np.frombuffer(packed(idx, num_classes), np.uint8)].tobytes()

    monkeypatch.setattr(pseudo, "pack_indices", lsb_first)
    v = judge(tmp_path, ["teacher1"])
    assert v.verdict == replay.DIVERGED, v.summary()
    d = v.divergence
    assert (d.src, d.reason) == ("teacher1", "structural")
    assert d.field.startswith("body.pseudo.khot.x (byte ")


def test_a_protocol_field_change_is_caught(tmp_path, monkeypatch):
    class ClassesReplyV2(messages.ClassesReply):
        coverage: float = 1.0  # one more field on the wire

    original = messages.ClassesReply
    for module in list(sys.modules.values()):  # every module that builds the body
        if getattr(module, "ClassesReply", None) is original:
            monkeypatch.setattr(module, "ClassesReply", ClassesReplyV2)
    monkeypatch.setitem(messages.KIND_OF, ClassesReplyV2, messages.CLASSES_REPLY)
    v = judge(tmp_path, ["teacher1"])
    assert v.verdict == replay.DIVERGED, v.summary()
    d = v.divergence
    assert (d.src, d.seq, d.field, d.reason) == ("teacher1", 0, "body.coverage", "structural")
    assert d.recorded == "'<absent>'" and d.replayed == "1.0"


def test_the_student_is_judged_on_recorded_teacher_answers(tmp_path):
    # The student distils on the recorded teacher answers, not on a fresh teacher's: its
    # reports differ from the recording only by its own rounding.
    v = judge(tmp_path, ["student0"])
    assert v.verdict in (replay.IDENTICAL, replay.EQUIVALENT), v.summary()
    assert v.messages == 11  # 4 stage reports, 6 requests to the teachers, 1 shutdown ack
