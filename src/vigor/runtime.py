"""Settings for fast training on CPU: one torch thread, a malloc that keeps memory, no subnormal floats.

glibc returns every freed block above 128 KiB to the operating system and maps it anew on the next
allocation, so each iteration's large temporaries (30,720 x 30 descriptors, 60 x 512 x 351 surrogate
features) cost tens of thousands of page faults. Raising the mmap and trim thresholds keeps those
blocks in the heap: measured 6 % faster per planar iteration (BENCHMARKS.md). Elsewhere (musl, macOS,
Windows) nothing is changed.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
from collections.abc import Iterator

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory for reuse; returns whether it took effect."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    settings = ((_M_MMAP_THRESHOLD, 32 * 2**20), (_M_TRIM_THRESHOLD, 2**30), (_M_TOP_PAD, 256 * 2**20))
    return all(mallopt(option, value) == 1 for option, value in settings)


def configure_threads() -> None:
    """One torch intra-op thread unless ``OMP_NUM_THREADS`` says otherwise (see docs/decisions.md)."""
    import torch

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush subnormal floats to zero while the block runs (on this thread; torch's default afterwards).

    Late in training the gradients and Adam moments of a well-separating network underflow into subnormal
    floats, which the CPU handles in slow microcode: a Box Pusher discriminator fit took 39 s instead of
    11 s (BENCHMARKS.md). Flushing changes values only
    below 1.2e-38, i.e. nothing a float32 result could show. The flag is per thread, so it is set around
    the training loops only (never around the MuJoCo rollouts of other threads).
    """
    import torch

    flushing = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if flushing:
            torch.set_flush_denormal(False)
