"""Generic embedding model (paper Sec. IV-A): a place classifier whose CPM is the embedding.

The paper's pipeline (DeepLab v3+ -> scene graph -> GCN classifier) is replaced by an MLP on the
raw observation, trained once on the embedding session 2012-04-29; its class probability map
softmax(logits / T) is the embedding x that teachers and students consume.
"""

from __future__ import annotations

import numpy as np


class EmbeddingModel:
    """Frozen place classifier: obs [n, d] -> CPM float32 [n, num_classes]."""

    def __init__(self, obs: np.ndarray, labels: np.ndarray, num_classes: int, *, hidden: int,
                 epochs: int, lr: float, weight_decay: float, temperature: float, seed: int):
        import torch

        if len(obs) != len(labels) or len(obs) == 0:
            raise ValueError("embedding model needs a non-empty obs/labels pair of equal length")
        torch.set_num_threads(1)
        self.mean = obs.mean(0).astype(np.float32)
        self.std = (obs.std(0) + 1e-6).astype(np.float32)
        self.temperature = temperature
        gen = torch.Generator().manual_seed(int(seed))
        d = obs.shape[1]
        w1 = torch.randn(d, hidden, generator=gen) * np.sqrt(2.0 / d)
        w2 = torch.randn(hidden, num_classes, generator=gen) * np.sqrt(1.0 / hidden)
        params = [w1.requires_grad_(), torch.zeros(hidden, requires_grad=True),
                  w2.requires_grad_(), torch.zeros(num_classes, requires_grad=True)]
        xb = torch.from_numpy((obs - self.mean) / self.std)
        yb = torch.from_numpy(labels.astype(np.int64))
        opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
        for _ in range(epochs):  # full-batch Adam: deterministic on CPU
            opt.zero_grad()
            loss = torch.nn.functional.cross_entropy(self._logits(params, xb), yb)
            loss.backward()
            opt.step()
        self.params = [p.detach() for p in params]
        self.train_loss = float(loss.detach())

    @staticmethod
    def _logits(p, x):
        import torch

        return torch.relu(x @ p[0] + p[1]) @ p[2] + p[3]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            x = torch.from_numpy(((obs - self.mean) / self.std).astype(np.float32))
            z = self._logits(self.params, x) / self.temperature
            return torch.softmax(z, dim=1).numpy().astype(np.float32)
