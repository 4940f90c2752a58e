"""Generic embedding model (paper Sec. IV-A): a place classifier whose CPM is the embedding.

The paper's pipeline (DeepLab v3+ -> scene graph -> GCN classifier) is replaced by a one-hidden-
layer ReLU MLP on the raw observation, trained once on the embedding session 2012-04-29; its
class probability map softmax(logits / T) over |C| classes is the embedding x that teachers and
students consume. Plain NumPy (full-batch Adam, float32): deterministic, and a fresh process
does not pay for importing torch.
"""

from __future__ import annotations

import numpy as np


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class EmbeddingModel:
    """Frozen place classifier: obs [n, d] -> CPM float32 [n, num_classes]."""

    def __init__(self, obs: np.ndarray, labels: np.ndarray, num_classes: int, *, hidden: int,
                 epochs: int, lr: float, weight_decay: float, temperature: float, seed: int):
        if len(obs) != len(labels) or len(obs) == 0:
            raise ValueError("embedding model needs a non-empty obs/labels pair of equal length")
        if labels.min() < 0 or labels.max() >= num_classes:
            raise ValueError(f"labels must lie in 0..{num_classes - 1}")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xE3B]))
        self.mean = obs.mean(0)
        self.std = obs.std(0) + 1e-6
        self.temperature = temperature
        x = ((obs - self.mean) / self.std).astype(np.float32)
        n, d = x.shape
        onehot = np.zeros((n, num_classes), dtype=np.float32)
        onehot[np.arange(n), labels] = 1.0
        # He init for the ReLU layer, 1/sqrt(fan-in) for the output layer.
        p = [rng.standard_normal((d, hidden)) * np.sqrt(2.0 / d), np.zeros(hidden),
             rng.standard_normal((hidden, num_classes)) * np.sqrt(1.0 / hidden),
             np.zeros(num_classes)]
        p = [a.astype(np.float32) for a in p]
        m = [np.zeros_like(a) for a in p]
        v = [np.zeros_like(a) for a in p]
        b1, b2, eps = 0.9, 0.999, 1e-8
        for step in range(1, epochs + 1):
            h_pre = x @ p[0] + p[1]
            h = np.maximum(h_pre, 0.0)
            prob = _softmax(h @ p[2] + p[3])
            g_z = (prob - onehot) / n  # d(mean cross-entropy)/d(logits)
            g_h = (g_z @ p[2].T) * (h_pre > 0)
            grads = [x.T @ g_h, g_h.sum(0), h.T @ g_z, g_z.sum(0)]
            for i, g in enumerate(grads):  # Adam with L2 weight decay (as torch.optim.Adam)
                g = g + weight_decay * p[i]
                m[i] = b1 * m[i] + (1 - b1) * g
                v[i] = b2 * v[i] + (1 - b2) * g * g
                mh = m[i] / (1 - b1**step)
                vh = v[i] / (1 - b2**step)
                p[i] = p[i] - lr * mh / (np.sqrt(vh) + eps)
        self.params = p
        self.train_loss = float(-np.log(prob[np.arange(n), labels] + 1e-12).mean())

    def logits(self, obs: np.ndarray) -> np.ndarray:
        x = ((obs - self.mean) / self.std).astype(np.float32)
        p = self.params
        return np.maximum(x @ p[0] + p[1], 0.0) @ p[2] + p[3]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return _softmax(self.logits(obs) / self.temperature).astype(np.float32)
