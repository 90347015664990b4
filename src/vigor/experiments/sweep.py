"""Running a sweep's runs: their state, one run in this process, and the local process pool.

A run's state comes from its directory alone, so any number of sweep commands (and a cluster's jobs) agree:

* ``done``: ``summary.json`` exists and ``config.yaml`` equals the run's resolved config;
* ``stale``: a finished run of another config sits in the directory (never overwritten: remove it);
* ``running``: a process holds the run's lock (``vigor.runs.RunDirectory.lock``);
* ``failed``: the last attempt ended in an error, recorded in ``OUT/.sweep/failed/<id>.json`` with its log;
* ``resumable``: a checkpoint without a summary (a killed or preempted run), continued by the next attempt;
* ``pending``: nothing yet.

One attempt (:func:`execute`) trains from scratch, resumes from the checkpoint, or skips a done run. The
local launcher (:func:`run_local`) starts every attempt as its own ``python -m vigor.experiments.worker``
process with one torch thread, ``jobs`` at a time, so a killed or crashing run ends only itself; its
console output goes to ``OUT/.sweep/logs/<id>.log``.

The states come from the files alone, except that telling ``done`` from ``stale`` resolves the run's config:
only then, and to train, is :mod:`vigor.runner` (the methods and tasks: torch and more) imported.
"""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Literal

from vigor.errors import RunInterrupted, UserError
from vigor.experiments.spec import SweepRun, SweepSpec
from vigor.runs import LOCK, RunDirectory

State = Literal["done", "stale", "running", "failed", "resumable", "pending"]
STATES: tuple[State, ...] = ("done", "running", "resumable", "failed", "stale", "pending")


def bookkeeping(root: Path) -> Path:
    """The sweep's own folder under its output root (logs, failure records)."""
    return Path(root) / ".sweep"


def record_spec(spec: SweepSpec) -> None:
    """Note which spec file made the sweep under its output root (``vigor reproduce`` reads it)."""
    folder = bookkeeping(spec.out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sweep.json").write_text(
        json.dumps({"spec": str(spec.file.resolve()), "name": spec.name}) + "\n"
    )


def recorded_spec(root: Path) -> Path | None:
    """The spec file that made the sweep under ``root``, if it noted one and the file still exists."""
    try:
        path = Path(json.loads((bookkeeping(root) / "sweep.json").read_text())["spec"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return path if path.is_file() else None


def log_file(root: Path, run: SweepRun) -> Path:
    return bookkeeping(root) / "logs" / f"{_flat(run.id)}.log"


def failure_file(root: Path, run: SweepRun) -> Path:
    return bookkeeping(root) / "failed" / f"{_flat(run.id)}.json"


def _flat(run_id: str) -> str:
    return run_id.replace("/", "__")


def is_locked(directory: Path) -> bool:
    """Whether a process holds the run's lock (without taking it for longer than the test)."""
    lock = Path(directory) / LOCK
    if not lock.is_file():
        return False
    with open(lock, "a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def run_state(root: Path, run: SweepRun) -> State:
    """The state of ``run`` (module docstring)."""
    directory = RunDirectory(run.directory)
    if is_locked(run.directory):
        return "running"
    if (run.directory / "summary.json").is_file():
        return "done" if same_config(directory, run) else "stale"
    if failure_file(root, run).is_file():
        return "failed"
    if (directory.checkpoints / "state.pt").is_file():
        return "resumable"
    return "pending"


def same_config(directory: RunDirectory, run: SweepRun) -> bool:
    """Whether the run directory was started with ``run``'s resolved config."""
    from vigor.runner import read_run_config  # the methods and tasks, for a started run only

    try:
        return read_run_config(directory).to_dict() == run.resolved_values
    except UserError:
        return False


def states(spec: SweepSpec) -> dict[str, State]:
    """Every run's state by id."""
    return {run.id: run_state(spec.out, run) for run in spec.runs}


def execute(root: Path, run: SweepRun) -> str:
    """One attempt at ``run`` in this process: ``skipped`` (done), ``running elsewhere`` (another process
    holds its lock), ``finished`` or ``resumed``.

    Raises ``UserError`` for a stale directory or the run's own bad input;
    ``RunInterrupted`` when a signal stopped it at a safe point (its checkpoint is then on disk).
    """
    from vigor.runner import read_run_config, train

    directory = RunDirectory(run.directory)
    state = run_state(root, run)
    if state == "done":
        return "skipped"
    if state == "stale":
        raise UserError(f"{run.directory}: holds a finished run of another config; remove it to rerun")
    if state == "running":  # another sweep (or a cluster job) has it: not this attempt's failure
        return "running elsewhere"
    started = (directory.path / "config.yaml").is_file()
    if started and not same_config(directory, run):
        raise UserError(f"{run.directory}: holds a started run of another config; remove it to rerun")
    config = read_run_config(directory) if started else run.config()
    train(config, directory, resume=started)
    failure_file(root, run).unlink(missing_ok=True)
    return "resumed" if started else "finished"


def record_failure(root: Path, run: SweepRun, error: str, returncode: int | None = None) -> None:
    """Write the failure record of ``run`` (its error, exit status and log file)."""
    file = failure_file(root, run)
    file.parent.mkdir(parents=True, exist_ok=True)
    record = {"run": run.id, "error": error, "returncode": returncode, "log": str(log_file(root, run)),
              "time": time.strftime("%Y-%m-%d %H:%M:%S")}  # fmt: skip
    file.write_text(json.dumps(record, indent=1) + "\n")


def read_failure(root: Path, run: SweepRun) -> dict[str, Any] | None:
    file = failure_file(root, run)
    try:
        return json.loads(file.read_text())
    except (OSError, ValueError):
        return None


def attempt_in_process(root: Path, run: SweepRun) -> str:
    """:func:`execute` with the failure recorded (what a worker process and a Slurm job run)."""
    try:
        return execute(root, run)
    except RunInterrupted:
        raise
    except UserError as error:
        record_failure(root, run, str(error))
        raise
    except Exception as error:  # a crash of the run: record it for `vigor sweep status`, then re-raise
        record_failure(root, run, f"{type(error).__name__}: {error}\n{traceback.format_exc()}")
        raise


def todo(spec: SweepSpec) -> list[SweepRun]:
    """The runs an attempt has to start: all but the done and running ones, and never a stale one."""
    return [run for run in spec.runs if run_state(spec.out, run) in ("pending", "resumable", "failed")]


def worker_command(spec: SweepSpec, run: SweepRun) -> list[str]:
    """The command of one local attempt: ``python -m vigor.experiments.worker SPEC OUT RUN_ID``."""
    return [sys.executable, "-m", "vigor.experiments.worker", str(spec.file), str(spec.out), run.id]


def run_local(
    spec: SweepSpec,
    jobs: int | None = None,
    on_event: Callable[[SweepRun, str], None] | None = None,
) -> dict[str, str]:
    """Run every run still to do, ``jobs`` worker processes at a time (default: the number of cores);
    returns each attempted run's outcome (``finished``, ``resumed``, ``failed (...)``) by id."""
    runs = todo(spec)
    record_spec(spec)
    jobs = max(1, jobs or os.cpu_count() or 1)
    outcomes: dict[str, str] = {}

    def attempt(run: SweepRun) -> None:
        if on_event:
            on_event(run, "started")
        resuming = (run.directory / "config.yaml").is_file()
        log = log_file(spec.out, run)
        log.parent.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        with log.open("a") as handle:
            handle.write(
                f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(worker_command(spec, run))}\n"
            )
            handle.flush()
            returncode = subprocess.run(
                worker_command(spec, run), stdout=handle, stderr=subprocess.STDOUT, env=env, check=False
            ).returncode
        if returncode == 0:
            outcomes[run.id] = "resumed" if resuming else "finished"
        else:
            if read_failure(spec.out, run) is None:  # killed before it could record anything itself
                record_failure(spec.out, run, f"the worker ended with exit status {returncode}", returncode)
            outcomes[run.id] = f"failed (exit status {returncode})"
        if on_event:
            on_event(run, outcomes[run.id])

    with ThreadPoolExecutor(max_workers=jobs) as pool:  # threads only wait on the worker processes
        list(pool.map(attempt, runs))
    return outcomes


def summaries(spec: SweepSpec, runs: Iterable[SweepRun] | None = None) -> dict[str, dict[str, Any]]:
    """The ``summary.json`` of every done run by id."""
    found = {}
    for run in spec.runs if runs is None else runs:
        if run_state(spec.out, run) == "done":
            found[run.id] = RunDirectory(run.directory).read_summary()
    return found
