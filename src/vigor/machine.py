"""What this machine offers a run, without importing torch (the sweep launcher and the CLI's quick commands
use it): the cores this process may use and the thread count a run takes from them."""

from __future__ import annotations

import os

from vigor.errors import UserError

#: the variable a user (or a sweep, for its workers) sets to choose the thread count without ``--threads``
THREADS_VARIABLE = "OMP_NUM_THREADS"


def available_cores() -> int:
    """The cores this process may run on: inside a Slurm job its ``SLURM_CPUS_PER_TASK`` (a node without
    CPU binding shows every core in the affinity), else its CPU affinity (which taskset restricts)."""
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "").strip()
    if slurm.isdigit() and int(slurm) > 0:
        return int(slurm)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def thread_count(requested: int | None = None) -> int:
    """The torch intra-op threads of a run: ``requested`` (``--threads``), else ``OMP_NUM_THREADS``, else
    every available core (docs/decisions.md: what changes with the thread count)."""
    if requested is not None:
        if not 1 <= requested <= 4096:
            raise UserError(f"--threads {requested}: give a whole number from 1 to 4096")
        return requested
    text = os.environ.get(THREADS_VARIABLE, "").strip()
    if not text:
        return available_cores()
    first = text.split(",")[0].strip()  # OpenMP's nested form "4,2": the outer level is ours
    if not first.isdigit() or not 1 <= int(first) <= 4096:
        raise UserError(f"{THREADS_VARIABLE}={text!r}: give a whole number of threads from 1 to 4096")
    return int(first)


#: OpenMP's wait policy, which a run sets to PASSIVE unless the user chose one (see :func:`wait_passively`)
WAIT_POLICY_VARIABLE = "OMP_WAIT_POLICY"


def wait_passively() -> None:
    """Make OpenMP's idle threads sleep rather than spin (``OMP_WAIT_POLICY=PASSIVE``) unless the user set a
    policy; it must happen before torch loads OpenMP. With the default policy two runs of two threads each
    on two cores took 5x as long as two runs of one thread (every thread spins on a core another process
    needs); passive waiting makes a single two-thread run 15-22 % slower than spinning and keeps two such
    runs within 1.2-1.6x of the one-thread pair (BENCHMARKS.md, "Threads")."""
    os.environ.setdefault(WAIT_POLICY_VARIABLE, "PASSIVE")
