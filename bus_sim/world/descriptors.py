"""Simulated 4,096-d VPR descriptors of three documented qualities (Appendix A, Stage II).

A simulated backbone sees the place content S and the nuisance part N = obs - S of each frame:
d = normalise(tanh(P_b (S + nu_b N) / sqrt(D_obs)) + tau_b e). nu_b is how much appearance
change leaks into the descriptor, tau_b the descriptor's own noise. The orders follow the
published robustness ranking (MixVPR > AnyLoc > NetVLAD on appearance-change benchmarks); the
numbers themselves are chosen, not fitted.
"""

from __future__ import annotations

import zlib

import numpy as np

# name -> (nu: nuisance leakage, tau: descriptor noise)
BACKBONES: dict[str, tuple[float, float]] = {
    "netvlad": (0.9, 0.6),
    "anyloc": (0.6, 0.4),
    "mixvpr": (0.45, 0.3),
}


def simulated_descriptors(obs: np.ndarray, scene: np.ndarray, backbone: str, dim: int,
                          seed: int, frame_rng: np.random.Generator) -> np.ndarray:
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)}")
    nu, tau = BACKBONES[backbone]
    key = zlib.crc32(backbone.encode())
    prng = np.random.default_rng(np.random.SeedSequence([seed, 0xD35C, key]))
    d_obs = obs.shape[1]
    proj = prng.standard_normal((d_obs, dim)).astype(np.float32)
    z = scene + nu * (obs - scene)
    h = np.tanh(z.astype(np.float32) @ proj / np.float32(np.sqrt(d_obs)))
    h += np.float32(tau) * frame_rng.standard_normal(h.shape, dtype=np.float32)
    h /= np.linalg.norm(h, axis=1, keepdims=True) + np.float32(1e-12)
    return h.astype(np.float32)
