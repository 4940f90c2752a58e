"""Continued SGD training of one MLP per label head (shared by the FT and Replay baselines)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from agents.learning.mlp import MLP, one_thread


@dataclass(frozen=True)
class SGDConfig:
    """Plain SGD with momentum (paper: "MLP trained using SGD"); a priori values, not tuned."""

    hidden: int = 128  # smaller than the CCL MLP's 4,096 to fit 25 sessions x 15 runs on 1 core
    lr: float = 0.05
    momentum: float = 0.9
    batch_size: int = 64
    epochs: int = 5  # passes over each task's training set (when until_loss is None)
    weight_decay: float = 0.0
    # Inputs are multiplied by this (None: sqrt(dim)). Unit-norm 4,096-d descriptors have
    # components ~ 1/64; unscaled, 8 epochs of SGD at lr 0.05 fit only 11 % of one session's
    # training set (measured), so the baseline would be untrained rather than forgetful.
    input_scale: float | None = None
    # Stopping rule. None: exactly `epochs` passes per task (the domain-incremental table's
    # FT). A float: train each head until the mean cross-entropy over the task's whole
    # training set, measured after every pass, is <= until_loss -- the task is fit -- or
    # until max_epochs passes, whichever comes first ("trained to convergence").
    until_loss: float | None = None
    max_epochs: int = 300

    def __post_init__(self) -> None:
        if self.until_loss is not None and not self.until_loss > 0:
            raise ValueError(f"until_loss must be > 0 or None, got {self.until_loss}")
        if self.epochs < 1 or self.max_epochs < 1:
            raise ValueError(f"epochs and max_epochs must be >= 1, got {self.epochs}, "
                             f"{self.max_epochs}")


# FT and Replay "trained to convergence" (the class-incremental experiment): every task fit to
# a mean training cross-entropy of 0.01 nats (the true class gets ~99 % probability on
# average), at most 300 passes. Set once a priori, not tuned on test accuracy.
CONVERGED = SGDConfig(until_loss=0.01, max_epochs=300)


@dataclass(frozen=True)
class FitRecord:
    """What one task's training did, per head: passes made, final training loss, whether the
    stopping rule's loss was reached (always True for a fixed number of epochs)."""

    epochs: tuple[int, ...]
    train_loss: tuple[float, ...]
    converged: tuple[bool, ...]


class _MomentumSGD:
    """torch.optim.SGD's update (momentum, no dampening, no Nesterov), written out: creating a
    torch.optim optimiser imports torch._dynamo, which costs ~14 s per process on this machine.
        buf = momentum * buf + (grad + weight_decay * p);  p -= lr * buf
    """

    def __init__(self, params: list[torch.Tensor], cfg: SGDConfig) -> None:
        self.params, self.cfg = params, cfg
        self.bufs: list[torch.Tensor | None] = [None] * len(params)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        c = self.cfg
        for i, p in enumerate(self.params):
            if p.grad is None:
                continue
            g = p.grad if c.weight_decay == 0 else p.grad + c.weight_decay * p
            buf = self.bufs[i]
            if buf is None:
                buf = self.bufs[i] = g.clone()
            else:
                buf.mul_(c.momentum).add_(g)
            p.add_(buf, alpha=-c.lr)


class HeadMLPs:
    """One MLP (and its optimiser state) per head, trained in place task after task."""

    def __init__(self, dim: int, classes: tuple[int, ...], cfg: SGDConfig, seed: int) -> None:
        self.cfg = cfg
        self.scale = float(np.sqrt(dim)) if cfg.input_scale is None else float(cfg.input_scale)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.models = [MLP(dim, c, cfg.hidden, self.gen) for c in classes]
        self.opts = [_MomentumSGD(list(m.parameters()), cfg) for m in self.models]
        self.records: list[FitRecord] = []  # one per train() call (task)

    def _tensor(self, X: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32) * np.float32(self.scale))

    def train(self, X: np.ndarray, labels: np.ndarray) -> FitRecord:
        """Mini-batch SGD on (X, labels [n, H]) for every head: cfg.epochs passes, or until
        the stopping rule (cfg.until_loss, cfg.max_epochs) is met. Appends a FitRecord."""
        c = self.cfg
        epochs, losses, done = [], [], []
        with one_thread():
            Xt = self._tensor(X)
            n = Xt.shape[0]
            for h, (model, opt) in enumerate(zip(self.models, self.opts, strict=True)):
                yt = torch.from_numpy(np.ascontiguousarray(labels[:, h], dtype=np.int64))
                cap = c.epochs if c.until_loss is None else c.max_epochs
                loss_all, e = float("nan"), 0
                while e < cap:
                    model.train()
                    perm = torch.randperm(n, generator=self.gen)
                    for s in range(0, n, c.batch_size):
                        idx = perm[s : s + c.batch_size]
                        loss = nn.functional.cross_entropy(model(Xt[idx]), yt[idx])
                        opt.zero_grad(set_to_none=True)
                        loss.backward()
                        opt.step()
                    e += 1
                    if c.until_loss is not None:
                        loss_all = self._loss(model, Xt, yt)
                        if loss_all <= c.until_loss:
                            break
                model.eval()
                if c.until_loss is None:
                    loss_all = self._loss(model, Xt, yt)
                epochs.append(e)
                losses.append(loss_all)
                done.append(c.until_loss is None or loss_all <= c.until_loss)
        rec = FitRecord(tuple(epochs), tuple(losses), tuple(done))
        self.records.append(rec)
        return rec

    @staticmethod
    def _loss(model: nn.Module, Xt: torch.Tensor, yt: torch.Tensor) -> float:
        """Mean cross-entropy over the whole training set (the stopping rule's measure)."""
        model.eval()
        with torch.no_grad():
            return float(nn.functional.cross_entropy(model(Xt), yt))

    def predict(self, X: np.ndarray) -> np.ndarray:
        with one_thread(), torch.no_grad():
            Xt = self._tensor(X)
            return np.stack([m(Xt).argmax(dim=1).numpy() for m in self.models], axis=1).astype(
                np.int64
            )
