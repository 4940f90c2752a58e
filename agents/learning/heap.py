"""Keep freed training buffers in the process's heap instead of handing them back to the OS.

A training step allocates and frees tensors of 50 KB-2 MB (activations, gradients). glibc's
malloc serves blocks above its mmap threshold with fresh mmap()s and trims the heap's top when
it frees, so each step page-faults its buffers in again: 243,552 minor page faults in a
process of three distillations against 29,910 with the settings below, and 12-24 % of a
distillation's CPU at the same peak RSS (`python -m benchmarks.bench_heap`, two runs,
docs/benchmarks.md). Raising both thresholds keeps the pages. Where the memory sits never
changes a computed value (torch aligns every buffer to 64 bytes either way; the benchmark
compares the models' digests); the cost is that a process keeps its peak heap after training.
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt(3) parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest (HEAP_MAX / 2 on 64-bit): every training buffer
TRIM_THRESHOLD = 1 << 30  # trim the heap's top only when a GiB of it is free

_state: bool | None = None  # None: not tried yet in this process


def keep_freed_memory() -> bool:
    """Set the thresholds once per process; False where the C library has no mallopt (not
    glibc), which leaves the allocator as it was (and is not tried again)."""
    global _state
    if _state is None:
        try:
            mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
        except (OSError, AttributeError):
            _state = False
        else:
            _state = bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
                mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    return _state
