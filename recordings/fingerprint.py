"""The machine's numeric fingerprint: what decides how its float results round.

Two runs of the same scenario and seed send the same bytes when their fingerprints are equal;
when they differ (another CPU, vector width, BLAS kernel or library version), floats may differ
in their last bits and a replay can only be *equivalent* (docs/recordings.md). Read-only: the
numeric environment variables are recorded, never set.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

# Environment variables that change which kernel a numeric library picks.
NUMERIC_ENV = ("ATEN_CPU_CAPABILITY", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "MKL_CBWR",
               "MKL_ENABLE_INSTRUCTIONS", "NPY_DISABLE_CPU_FEATURES")
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl",
                "avx512_vnni", "avx512_bf16", "amx_tile", "asimd", "sve")
LIBRARIES = ("numpy", "scipy", "torch", "msgspec", "eclipse-zenoh")


def _cpu() -> tuple[str, list[str]]:
    """CPU model name and the vector extensions it reports (Linux /proc/cpuinfo)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")[:200_000]
    except OSError:
        return platform.processor() or "unknown", []
    model = re.search(r"^(?:model name|Model|CPU part)\s*:\s*(.+)$", text, re.M)
    flags = re.search(r"^(?:flags|Features)\s*:\s*(.+)$", text, re.M)
    have = set(flags.group(1).split()) if flags else set()
    return (model.group(1).strip() if model else "unknown"), [f for f in VECTOR_FLAGS
                                                               if f in have]


def _version(name: str) -> str | None:
    try:
        return version(name)
    except PackageNotFoundError:
        return None


def _blas() -> list[dict[str, str]]:
    """Every BLAS/OpenMP pool loaded in this process, with the kernel it picked."""
    import numpy  # noqa: F401 - loads numpy's OpenBLAS
    import scipy.linalg  # noqa: F401 - loads scipy's
    from threadpoolctl import threadpool_info

    return sorted(({k: str(v) for k, v in info.items()
                    if k in ("user_api", "internal_api", "version", "architecture",
                             "threading_layer")}
                   for info in threadpool_info()), key=lambda d: json.dumps(d, sort_keys=True))


def _torch_capability() -> str | None:
    try:
        import torch
    except ImportError:
        return None
    return str(torch.backends.cpu.get_cpu_capability())


@lru_cache(maxsize=1)
def numeric_fingerprint() -> dict[str, object]:
    """The fingerprint of this process's numeric stack (cached: it cannot change)."""
    model, flags = _cpu()
    return {
        "machine": platform.machine(),
        "cpu": model,
        "cpu_vector_flags": flags,
        "torch_cpu_capability": _torch_capability(),
        "blas": _blas(),
        "libraries": {name: _version(name) for name in LIBRARIES},
        "python": platform.python_version(),
        "env": {k: os.environ[k] for k in NUMERIC_ENV if k in os.environ},
    }


def fingerprint_id(fp: dict[str, object]) -> str:
    """A short stable id of a fingerprint (results.csv's `fingerprint` column)."""
    return hashlib.blake2b(json.dumps(fp, sort_keys=True).encode(), digest_size=6).hexdigest()


def differences(a: dict[str, object], b: dict[str, object]) -> list[str]:
    """The fingerprint entries that differ, as `key: a -> b` lines."""
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]
