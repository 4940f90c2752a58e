"""The paper's place classifier: an MLP with one hidden layer of 4,096 units (Sec. V-A)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 - torch's own spelling

from agents.learning import heap, kernels
from agents.learning.kernels import Kernels, use_kernels
from agents.learning.metrics import macro_accuracy

__all__ = ["DEFAULT_HIDDEN", "MLP", "Kernels", "TrainConfig", "distill", "evaluate",
           "predict_proba", "state_digest", "train_supervised", "use_kernels"]

# An input batch: a dense float tensor [n, d], or the non-zeros of each row (indices [n, m],
# values [n, m]) for the first layer's embedding bag (agents.learning.kernels).
Input = torch.Tensor | tuple[torch.Tensor, torch.Tensor]

# Paper Sec. V-A: "MLP with a hidden layer of 4,096 dimensions".
DEFAULT_HIDDEN = 4096


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings shared by supervised training and distillation.

    Defaults were chosen on this CPU so that the largest distillation set of the protocol
    (C = 100 classes x N = 100 pseudo-samples per class = 10,000 samples) trains in well under
    a minute on one thread (measured in benchmarks/bench_ccl_inprocess.py), while a
    10-class x ~100-sample supervised set converges (training loss near zero).
    Adam (lr 1e-3) with full-|C| softmax head; a fixed number of optimiser steps rather than
    epochs keeps cost independent of dataset size at the low end and bounded at the high end.
    """

    hidden: int = DEFAULT_HIDDEN
    lr: float = 1e-3
    batch_size: int = 128
    min_epochs: int = 5  # at least this many passes over the data ...
    steps: int = 200  # ... and at least this many optimiser steps (small sets need more passes)
    max_epochs: int = 60  # hard cap on passes for tiny sets
    weight_decay: float = 0.0
    temperature: float = 1.0  # distillation temperature T (Hinton et al.); 1 = plain CE on P

    def epochs_for(self, n: int) -> int:
        """Number of passes so that total steps >= `steps` (capped), at least `min_epochs`."""
        per_epoch = max(1, -(-n // self.batch_size))
        need = -(-self.steps // per_epoch)
        return int(min(self.max_epochs, max(self.min_epochs, need)))


class MLP(nn.Module):
    """x [n, d] -> logits [n, |C|] through one ReLU hidden layer."""

    def __init__(self, in_dim: int, num_classes: int, hidden: int, generator: torch.Generator):
        super().__init__()
        self.in_dim = int(in_dim)
        self.num_classes = int(num_classes)
        self.hidden = int(hidden)
        with torch.random.fork_rng(devices=[]):  # nn.Linear's own init draws from global RNG
            self.fc1 = nn.Linear(in_dim, hidden)
            self.fc2 = nn.Linear(hidden, num_classes)
        # Explicit seeded init (the default init would draw from torch's global RNG).
        for layer in (self.fc1, self.fc2):
            bound = 1.0 / float(np.sqrt(layer.in_features))
            with torch.no_grad():
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
        if kernels.current().sparse_input:
            # The same values stored column-major: row c of W1^T (class c's weights into the
            # hidden layer) is contiguous, the embedding bag's table.
            self.fc1.weight = nn.Parameter(self.fc1.weight.detach().t().contiguous().t())

    def forward(self, x: Input) -> torch.Tensor:
        if isinstance(x, tuple):  # sum of the rows' weighted W1^T rows: x W1^T for sparse x
            idx, val = x
            h = F.embedding_bag(idx, self.fc1.weight.t(), per_sample_weights=val,
                                mode="sum") + self.fc1.bias
        else:
            h = self.fc1(x)
        return self.fc2(h.relu_())  # in place: the same values, one 2 MB tensor fewer a step


def _inputs(X: np.ndarray) -> tuple[Callable[[torch.Tensor | slice], Input], bool]:
    """Rows of X as model inputs: (take(rows) -> input batch, whether sparse)."""
    sp = kernels.sparse_rows(X)
    if sp is None:
        Xt = torch.from_numpy(X)
        return (lambda rows: Xt[rows]), False
    idx, val = torch.from_numpy(sp[0]), torch.from_numpy(sp[1])
    return (lambda rows: (idx[rows], val[rows])), True


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Train on one thread (shared 2-core machine) and restore the caller's setting after."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(prev)


def _check_X(X: np.ndarray, name: str = "X") -> np.ndarray:
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty 2-D array, got shape {X.shape}")
    if not np.issubdtype(X.dtype, np.floating):
        raise TypeError(f"{name} must be a float array, got dtype {X.dtype}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or Inf")
    return np.ascontiguousarray(X, dtype=np.float32)


def _fit(
    X: np.ndarray,
    target: np.ndarray,
    num_classes: int,
    seed: int,
    cfg: TrainConfig,
    soft: bool,
) -> MLP:
    """Mini-batch Adam on cross-entropy; `target` is int labels (hard) or P [n, C] (soft)."""
    heap.keep_freed_memory()  # a step's buffers stay paged in (agents/learning/heap.py)
    with one_thread():
        g = torch.Generator().manual_seed(int(seed))
        model = MLP(X.shape[1], num_classes, cfg.hidden, g)
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                               fused=True if kernels.current().fused_adam else None)
        take, _ = _inputs(X)
        Tt = torch.from_numpy(target)
        n = X.shape[0]
        T = float(cfg.temperature)
        model.train()
        for _ in range(cfg.epochs_for(n)):
            perm = torch.randperm(n, generator=g)
            for s in range(0, n, cfg.batch_size):
                idx = perm[s : s + cfg.batch_size]
                logits = model(take(idx))
                if soft:
                    # Hinton distillation: cross-entropy of the student's softmax(z/T) against
                    # the teacher's P(y|x); T^2 keeps gradient scale comparable across T.
                    logp = torch.log_softmax(logits / T, dim=1)
                    loss = -(Tt[idx] * logp).sum(dim=1).mean() * (T * T)
                else:
                    loss = nn.functional.cross_entropy(logits, Tt[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
        model.eval()
    return model


def train_supervised(
    X: np.ndarray,
    y: np.ndarray,
    num_classes: int,
    *,
    seed: int,
    config: TrainConfig | None = None,
) -> MLP:
    """Supervised learning L(T) (paper eq. M_0 = L(T_0)) on hard labels; head covers all |C|."""
    cfg = config or TrainConfig()
    X = _check_X(X)
    y = np.asarray(y)
    if y.shape != (X.shape[0],) or not np.issubdtype(y.dtype, np.integer):
        raise ValueError(
            f"y must be an int array of shape ({X.shape[0]},), got {y.shape} {y.dtype}")
    if num_classes < 1 or y.min() < 0 or y.max() >= num_classes:
        raise ValueError(f"labels must lie in [0, {num_classes}), got [{y.min()}, {y.max()}]")
    return _fit(X, y.astype(np.int64), int(num_classes), seed, cfg, soft=False)


def distill(
    X: np.ndarray,
    P: np.ndarray,
    num_classes: int,
    *,
    seed: int,
    config: TrainConfig | None = None,
) -> MLP:
    """Distillation L-bar on pseudo-samples {(x, P(y|x))} (paper eq. M_1 = L-bar(...))."""
    cfg = config or TrainConfig()
    X = _check_X(X)
    P = _check_X(P, "P")
    if P.shape != (X.shape[0], num_classes):
        raise ValueError(f"P must have shape ({X.shape[0]}, {num_classes}), got {P.shape}")
    if np.any(P < 0) or not np.allclose(P.sum(axis=1), 1.0, atol=1e-3):
        raise ValueError("P rows must be non-negative and sum to 1")
    return _fit(X, P, int(num_classes), seed, cfg, soft=True)


def predict_proba(model: MLP, X: np.ndarray, batch_size: int = 4096) -> np.ndarray:
    """The class probability map (CPM) P(y|x) [n, |C|] as float32."""
    X = _check_X(X)
    if X.shape[1] != model.in_dim:
        raise ValueError(f"X has {X.shape[1]} features, model expects {model.in_dim}")
    out = np.empty((X.shape[0], model.num_classes), dtype=np.float32)
    take, _ = _inputs(X)
    with one_thread(), torch.no_grad():
        for a, b in kernels.chunks(X.shape[0], batch_size):
            out[a:b] = torch.softmax(model(take(slice(a, b))), dim=1).numpy()
    return out


def evaluate(model: MLP, X: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(top-1 accuracy, macro accuracy = mean over classes present in y of per-class recall)."""
    y = np.asarray(y)
    pred = predict_proba(model, X).argmax(axis=1)
    if y.shape != pred.shape:
        raise ValueError(f"y must have shape {pred.shape}, got {y.shape}")
    return float(np.mean(pred == y)), macro_accuracy(pred, y)


def evaluate_retention(model: MLP, X: np.ndarray, y: np.ndarray, original: np.ndarray
                       ) -> tuple[float, float, float]:
    """(top-1, macro, retention): retention = top-1 on the rows whose label is one of the
    `original` classes (0.0 if none is), i.e. what is left of what the model knew first."""
    y = np.asarray(y)
    pred = predict_proba(model, X).argmax(axis=1)
    if y.shape != pred.shape:
        raise ValueError(f"y must have shape {pred.shape}, got {y.shape}")
    mine = np.isin(y, np.asarray(original))
    kept = float(np.mean(pred[mine] == y[mine])) if mine.any() else 0.0
    return float(np.mean(pred == y)), macro_accuracy(pred, y), kept


def state_digest(model: MLP) -> str:
    """SHA-256 of all parameters, to check determinism and identify models in logs."""
    import hashlib

    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().numpy().tobytes())
    return h.hexdigest()
