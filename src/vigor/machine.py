"""What this machine offers a run, without importing torch (the sweep launcher and the CLI's quick commands
use it): the cores this process may use and the thread count a run takes from them."""

from __future__ import annotations

import os
from collections.abc import Mapping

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


#: OpenMP's wait policy and GNU OpenMP's spin count, which a run sets unless the user chose either
#: (see :func:`wait_settings`)
WAIT_POLICY_VARIABLE = "OMP_WAIT_POLICY"
SPIN_COUNT_VARIABLE = "GOMP_SPINCOUNT"
#: how many turns of GNU OpenMP's busy-wait loop an idle thread spins before it sleeps: some microseconds
#: (BENCHMARKS.md, "Threads": the Zen 5 measurement of 100 to 30,000)
SPIN_COUNT = 1000


def wait_settings(environ: Mapping[str, str]) -> dict[str, str]:
    """The OpenMP variables a run adds to ``environ``: passive waiting (``OMP_WAIT_POLICY=PASSIVE``) after a
    brief spin (``GOMP_SPINCOUNT``, which torch's GNU OpenMP reads before the policy; other OpenMP runtimes
    sleep at once), or nothing when the user set either variable.

    With OpenMP's default (spinning for about 3 ms) two runs of two threads each on two cores took 5x as
    long as two runs of one thread: every idle thread spins on a core another process needs. Sleeping at
    once costs a single run's small kernels a wake-up each: on the Zen 5 the brief spin took a quarter off
    the planar iteration on two threads (median ratio 0.75 over seven rounds), and two such runs side by
    side took 16 % longer with it than with passive waiting (median; 6-29 %; BENCHMARKS.md, "Threads")."""
    if WAIT_POLICY_VARIABLE in environ or SPIN_COUNT_VARIABLE in environ:
        return {}
    return {WAIT_POLICY_VARIABLE: "PASSIVE", SPIN_COUNT_VARIABLE: str(SPIN_COUNT)}


def wait_briefly() -> None:
    """Set :func:`wait_settings` in this process's environment; it must happen before torch loads OpenMP."""
    os.environ.update(wait_settings(os.environ))
