"""MLP: default size, determinism, full-|C| head, metrics, validation, distillation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.learning.ccl.features import to_rrf
from agents.learning.ccl.synthetic import synthetic_sessions
from agents.learning.mlp import (
    DEFAULT_HIDDEN,
    MLP,
    Kernels,
    TrainConfig,
    distill,
    evaluate,
    predict_proba,
    state_digest,
    train_supervised,
    use_kernels,
)

SMALL = TrainConfig(hidden=64, steps=80)


def _blobs(seed: int, C: int = 8, per: int = 20) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(C), per)
    X = np.eye(C, dtype=np.float32)[y] * 2.0 + 0.3 * rng.standard_normal((y.size, C))
    return X.astype(np.float32), y


def test_default_hidden_is_paper_4096() -> None:
    assert DEFAULT_HIDDEN == 4096 and TrainConfig().hidden == 4096
    X, y = _blobs(0)
    m = train_supervised(X, y, 8, seed=0, config=TrainConfig(steps=1, min_epochs=1))
    assert m.fc1.out_features == 4096 and m.fc2.out_features == 8


def test_same_seed_identical_weights_and_predictions() -> None:
    X, y = _blobs(1)
    a = train_supervised(X, y, 8, seed=7, config=SMALL)
    b = train_supervised(X, y, 8, seed=7, config=SMALL)
    c = train_supervised(X, y, 8, seed=8, config=SMALL)
    assert state_digest(a) == state_digest(b)
    assert np.array_equal(predict_proba(a, X), predict_proba(b, X))
    assert state_digest(a) != state_digest(c)


def test_training_leaves_global_torch_state_alone() -> None:
    X, y = _blobs(2)
    torch.manual_seed(123)
    before = torch.rand(3)
    threads = torch.get_num_threads()
    torch.manual_seed(123)
    train_supervised(X, y, 8, seed=0, config=SMALL)
    assert torch.equal(torch.rand(3), before)  # seeded init never draws from the global RNG
    assert torch.get_num_threads() == threads


def test_head_covers_all_classes_even_unseen() -> None:
    X, y = _blobs(3, C=8)
    keep = y < 4  # only classes 0..3 are known
    m = train_supervised(X[keep], y[keep], 8, seed=0, config=SMALL)
    P = predict_proba(m, X)
    assert P.shape == (X.shape[0], 8)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=1e-5)
    unknown, known = P[:, 4:].sum(axis=1).mean(), P[:, :4].sum(axis=1).mean()
    assert unknown < 0.5 * known  # unknown classes are outputs but get little mass


def test_evaluate_top1_and_macro_by_hand() -> None:
    # Identity network: prediction = argmax(x). Class 0: 3 of 4 right, class 1: 1 of 1 right.
    m = MLP(2, 2, 2, torch.Generator().manual_seed(0))
    with torch.no_grad():
        m.fc1.weight.copy_(torch.eye(2))
        m.fc1.bias.zero_()
        m.fc2.weight.copy_(torch.eye(2))
        m.fc2.bias.zero_()
    X = np.array([[1, 0], [1, 0], [1, 0], [0, 1], [0, 1]], np.float32)
    y = np.array([0, 0, 0, 0, 1])
    top1, macro = evaluate(m, X, y)
    assert top1 == pytest.approx(4 / 5)
    assert macro == pytest.approx((3 / 4 + 1.0) / 2)


def test_bad_inputs_raise() -> None:
    X, y = _blobs(4)
    bad = X.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        train_supervised(bad, y, 8, seed=0, config=SMALL)
    with pytest.raises(ValueError, match="labels"):
        train_supervised(X, y + 1, 8, seed=0, config=SMALL)
    with pytest.raises(ValueError, match="sum to 1"):
        distill(X, np.ones((X.shape[0], 8), np.float32), 8, seed=0, config=SMALL)
    with pytest.raises(TypeError):
        train_supervised(X.astype(np.int64), y, 8, seed=0, config=SMALL)


def test_distillation_transfers_a_teacher() -> None:
    """A student distilled from teacher CPMs on the teacher's own inputs matches it closely."""
    sessions, (Xt, yt) = synthetic_sessions(16, 2, 20, seed=0)
    X, y = to_rrf(sessions[0][0], 4), sessions[0][1]
    cfg = TrainConfig(hidden=128, steps=200)
    teacher = train_supervised(X, y, 16, seed=0, config=cfg)
    student = distill(X, predict_proba(teacher, X), 16, seed=1, config=cfg)
    acc_t, _ = evaluate(teacher, to_rrf(Xt, 4), yt)
    acc_s, _ = evaluate(student, to_rrf(Xt, 4), yt)
    agree = np.mean(predict_proba(teacher, X).argmax(1) == predict_proba(student, X).argmax(1))
    assert agree > 0.95
    assert acc_s > acc_t - 0.05 and acc_t > 3 / 16  # well above chance


# ---------------------------------------------------------------- kernels (docs/ccl.md, Speed)


def test_prediction_chunks_cover_every_row_in_parts_of_at_least_512() -> None:
    from agents.learning.kernels import CHUNK_ROWS, chunks

    for n in (1, 15, 511, 1023, 1024, 3464, 4096, 4100, 9000):
        parts = list(chunks(n, 4096))
        assert parts[0][0] == 0 and parts[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(parts, parts[1:], strict=False))
        for a, b in parts:  # a part is >= 512 rows, or a whole 4,096-block shorter than 1,024
            block = min(4096, n - (a // 4096) * 4096)
            assert b - a >= CHUNK_ROWS or (b - a == block and block < 2 * CHUNK_ROWS)


def test_chunked_prediction_is_bit_identical_to_one_pass() -> None:
    rng = np.random.default_rng(5)
    X = to_rrf(rng.random((1500, 24)).astype(np.float32), 6)
    m = MLP(24, 24, 256, torch.Generator().manual_seed(0))
    with torch.no_grad():
        one = torch.softmax(m(torch.from_numpy(X)), dim=1).numpy()
    np.testing.assert_array_equal(predict_proba(m, X), one)


def test_sparse_rows_of_khot_inputs_and_none_for_dense() -> None:
    from agents.learning.kernels import sparse_rows

    rng = np.random.default_rng(6)
    X = to_rrf(rng.random((50, 40)).astype(np.float32), 5)
    X[3] = 0.0
    X[3, 7] = 0.5  # a row with fewer non-zeros: padded with exact zeros
    with use_kernels(Kernels(sparse_input=True)):
        idx, val = sparse_rows(X)
        assert sparse_rows(rng.random((5, 40)).astype(np.float32)) is None  # dense (US)
    assert idx.shape == val.shape == (50, 5)
    rebuilt = np.zeros_like(X)
    np.add.at(rebuilt, (np.arange(50)[:, None], idx), val)
    np.testing.assert_array_equal(rebuilt, X)
    assert sparse_rows(X) is None  # the embedding bag is off by default


def test_embedding_bag_computes_the_dense_layer() -> None:
    rng = np.random.default_rng(7)
    X = to_rrf(rng.random((300, 32)).astype(np.float32), 4)
    y = rng.integers(0, 8, 300)
    with use_kernels(Kernels(sparse_input=True)):
        bag = train_supervised(X, y, 32, seed=3, config=SMALL)
        P_bag = predict_proba(bag, X)
    dense = train_supervised(X, y, 32, seed=3, config=SMALL)
    np.testing.assert_allclose(P_bag, predict_proba(dense, X), atol=1e-4)
    np.testing.assert_allclose(predict_proba(bag, X), P_bag, atol=1e-5)  # either layout path


def test_fused_adam_is_the_loop_up_to_rounding_and_deterministic() -> None:
    X, y = _blobs(8)
    fused = [train_supervised(X, y, 8, seed=4, config=SMALL) for _ in range(2)]
    assert state_digest(fused[0]) == state_digest(fused[1])
    with use_kernels(Kernels.earlier()):
        loop = train_supervised(X, y, 8, seed=4, config=SMALL)
    assert state_digest(loop) != state_digest(fused[0])  # rounded in another order ...
    np.testing.assert_allclose(predict_proba(loop, X), predict_proba(fused[0], X), atol=1e-3)
    assert np.array_equal(predict_proba(loop, X).argmax(1), predict_proba(fused[0], X).argmax(1))


def test_the_heap_setting_changes_no_bit_of_a_model() -> None:
    # agents/learning/heap.py changes where freed buffers go, never a value: the same
    # training in a process with glibc's defaults and in one with the setting.
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from agents.learning import heap\n"
            "from agents.learning.mlp import TrainConfig, state_digest, train_supervised\n"
            "if sys.argv[1] == 'off':\n"
            "    heap.keep_freed_memory = lambda: False\n"
            "rng = np.random.default_rng(5)\n"
            "X = rng.random((300, 20)).astype(np.float32)\n"
            "y = rng.integers(0, 5, 300)\n"
            "m = train_supervised(X, y, 5, seed=1, config=TrainConfig(hidden=64, steps=40))\n"
            "print(heap._state, state_digest(m))\n")
    out = {arm: subprocess.run([sys.executable, "-c", code, arm], check=True, text=True,
                               capture_output=True).stdout.split() for arm in ("on", "off")}
    assert out["on"][0] == "True" and out["off"][0] == "None"  # set in one, untouched in the other
    assert out["on"][1] == out["off"][1]
