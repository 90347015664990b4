"""Process settings and small run utilities: torch's thread count, independent work spread over the threads,
a malloc that keeps memory, no subnormal floats while training, the CPU's bfloat16 units, seeding, and the
per-phase timer of an iteration.

glibc returns every freed block above 128 KiB to the operating system and maps it anew on the next
allocation, so each iteration's large temporaries (30,720 x 30 descriptors, 60 x 512 x 351 surrogate
features) cost tens of thousands of page faults. Raising the mmap and trim thresholds keeps those
blocks in the heap (BENCHMARKS.md measures the gain). Elsewhere (musl, macOS, Windows) nothing is changed.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import resource
import signal
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import torch

from vigor import interrupts
from vigor.machine import thread_count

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


def onednn_bfloat16_supported() -> bool:
    """Whether oneDNN runs bfloat16 convolutions on this CPU: it needs AVX-512 (BW, VL, DQ) or
    AVX-NE-CONVERT, which AVX2-only CPUs (most laptops, many cluster nodes) lack. oneDNN reads this from
    the CPU's own feature flags, lowered only by its ISA cap (``ONEDNN_MAX_CPU_ISA``)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def native_bfloat16_units() -> str | None:
    """The CPU's bfloat16 matrix units that oneDNN can use: ``"amx"`` (AMX tiles: Sapphire Rapids and
    later Xeons), ``"avx512_bf16"`` (AVX-512 bfloat16 dot products without AMX: Zen 4 and later, Cooper
    Lake) or ``None`` (bfloat16 only emulated, or oneDNN capped below them, e.g. by
    ``ONEDNN_MAX_CPU_ISA=AVX2``). The ``auto`` precisions of the discriminators follow it (BENCHMARKS.md
    measures both kinds)."""
    if not onednn_bfloat16_supported():
        return None
    if getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)():
        return "amx"
    if getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)():
        return "avx512_bf16"
    return None


def configure_threads(requested: int | None = None) -> int:
    """Set torch's intra-op threads to :func:`thread_count` and return the count."""
    threads = thread_count(requested)
    torch.set_num_threads(threads)
    return threads


T = TypeVar("T")
#: the workers of :func:`run_concurrently`, by count (made once; their threads idle between calls)
_pools: dict[int, ThreadPoolExecutor] = {}
_pools_lock = threading.Lock()


def _forget_pools() -> None:
    """A forked child has the pools (and maybe a held lock) but not their threads: it makes its own."""
    global _pools_lock
    _pools.clear()
    _pools_lock = threading.Lock()


os.register_at_fork(after_in_child=_forget_pools)


def _single_threaded() -> None:
    """A worker's setup: one intra-op thread. A thread takes torch's default count on its first parallel
    operator or count query (which would undo an earlier setting), so that happens first."""
    torch.get_num_threads()
    torch.set_num_threads(1)


def _worker_pool(size: int) -> ThreadPoolExecutor:
    """``size`` started worker threads with one intra-op thread each.

    ``torch.set_num_threads`` sets the calling thread's OpenMP and MKL counts, and also the default that
    threads started later take; so every worker sets its own count to 1 while the caller waits for all of
    them, and the caller then sets the default back to its own count.
    """
    with _pools_lock:
        if size not in _pools:
            threads = torch.get_num_threads()
            pool = ThreadPoolExecutor(size, "vigor-worker", initializer=_single_threaded)
            started = threading.Barrier(size + 1)
            for _ in range(size):
                pool.submit(started.wait)
            started.wait()
            torch.set_num_threads(threads)
            _pools[size] = pool
        return _pools[size]


def run_concurrently(tasks: Sequence[Callable[[], T]], device: torch.device | None = None) -> list[T]:
    """``[task() for task in tasks]``, the tasks spread over ``torch.get_num_threads()`` worker threads that
    run every operator on one thread (in order on the calling thread when it has one thread, or when the
    tasks' ``device`` is not the CPU: spreading GPU work over threads gains nothing).

    For many independent pieces of similar size, such as the chunks of a reward pass, this beats torch's
    intra-op threads, which split every operator and join after it (BENCHMARKS.md, "Threads"), and each
    piece's result is the same whatever the thread count. The tasks run concurrently, so each must only
    write what no other task reads or writes. The caller's grad mode (per thread) carries over; other
    per-thread state, such as :func:`flush_denormals`, does not. (The discriminators' small training
    steps, split into member groups this way, gained nothing: BENCHMARKS.md.)
    """
    threads = min(torch.get_num_threads(), len(tasks))
    if threads <= 1 or (device is not None and device.type != "cpu"):
        return [task() for task in tasks]
    grad = torch.is_grad_enabled()

    def run(task: Callable[[], T]) -> T:
        with torch.set_grad_enabled(grad):
            return task()

    return list(_worker_pool(threads).map(run, tasks))


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush subnormal floats to zero while the block runs (on this thread; torch's default afterwards).

    Late in training the gradients and Adam moments of a well-separating network underflow into subnormal
    floats, which the CPU handles in slow microcode (BENCHMARKS.md measures the cost). Flushing changes
    values only below 1.2e-38, i.e. nothing a float32 result could show. The flag is per thread, so it is
    set around the training loops only (never around the MuJoCo rollouts of other threads).
    """
    flushing = torch.set_flush_denormal(True)
    try:
        yield
    finally:
        if flushing:
            torch.set_flush_denormal(False)


def exact_cuda_float32() -> None:
    """Make cuDNN's float32 convolutions IEEE float32 and deterministic, as the CPU's are.

    cuDNN runs float32 convolutions in TF32 (a 10-bit mantissa) by default on Ampere and later GPUs, so a
    float32 reward would differ from the CPU's at about 1e-3 relative, and its autotuner (benchmark mode)
    may pick a different, nondeterministic algorithm from one run to the next. These are process-wide
    flags, set when a CUDA ensemble is built (CUDA's float32 matrix products are IEEE already by default).
    """
    cudnn = torch.backends.cudnn
    if hasattr(cudnn, "fp32_precision"):  # torch >= 2.9; reading the legacy flag after this would raise
        cudnn.fp32_precision = "ieee"
    else:
        cudnn.allow_tf32 = False
    cudnn.deterministic = True
    cudnn.benchmark = False


def seed_everything(seed: int) -> torch.Generator:
    """Seed torch's global generator (what draws from it: the baselines' network initialisations and
    shuffles, SB3's policies; the discriminators own their generators) and return a generator for the
    policy samples, seeded with ``seed`` too."""
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


class PhaseTimer:
    """Accumulates wall time per named phase of an iteration: ``with timer("reward"): ...``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, phase: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start


# ---------------------------------------------------------------------------------------------- stopping
#: The signal that asked the running training to stop at its next safe point (0: none).
_stop_signal = 0
#: SIGUSR1 is the usual notice before a cluster's time limit or a preemption (``sbatch --signal=USR1@90``).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)


def stop_requested() -> int:
    """The signal number asking for a stop at the next safe point, or 0."""
    return _stop_signal


def _request_stop(number: int, frame: object) -> None:
    global _stop_signal
    if _stop_signal:  # asked twice: stop now, without the safe point
        signal.signal(number, signal.SIG_DFL)
        signal.raise_signal(number)
    _stop_signal = number


@contextlib.contextmanager
def stop_at_safe_points() -> Iterator[None]:
    """While the block runs, SIGTERM and SIGUSR1 (a cluster's notices before a time limit or preemption)
    and SIGINT (Ctrl-C) only set :func:`stop_requested`; the training loops check it at their safe
    points. A second signal stops at once. Outside the main thread (where handlers cannot be set)
    nothing changes."""
    global _stop_signal
    interrupts.raise_if_interrupted()  # a Ctrl-C during start-up whose KeyboardInterrupt was swallowed
    _stop_signal = 0
    try:
        previous = {number: signal.signal(number, _request_stop) for number in STOP_SIGNALS}
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        _stop_signal = 0


def resident_bytes() -> int:
    """This process's resident memory now (``/proc/self/statm``; its peak where that is missing)."""
    try:
        with open("/proc/self/statm") as handle:
            return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return peak_resident_bytes()


def peak_resident_bytes() -> int:
    """The most resident memory this process has held (``getrusage``: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == "darwin" else peak * 1024


def available_memory_bytes() -> int | None:
    """Memory this process can still allocate: ``MemAvailable`` of ``/proc/meminfo`` (Linux), else the
    physical memory, else None when unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
