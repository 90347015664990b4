"""Running a sweep's runs: their state, one run in this process, and the local process pool.

A run's state comes from its directory alone, so any number of sweep commands (and a cluster's jobs) agree:

* ``done``: ``summary.json`` holds a run's results and ``config.yaml`` equals the run's resolved config;
* ``damaged``: ``summary.json`` is no run's results (not JSON, no mapping, no test split, a metric that is
  no number), or the failure record is no failure record: never counted as done, never started again
  (remove the file, or the run directory, to rerun it), and ``vigor reproduce`` refuses a damaged result;
* ``stale``: a finished run of another config sits in the directory (never overwritten: remove it);
* ``running``: a process holds the run's lock (``vigor.runs.RunDirectory.lock``);
* ``failed``: the last attempt ended in an error, recorded in ``OUT/.sweep/failed/<id>.json`` with its log;
* ``resumable``: a checkpoint without a summary (a killed or preempted run), continued by the next attempt;
* ``pending``: nothing yet.

One attempt (:func:`execute`) trains from scratch, resumes from the checkpoint, or skips a done run. The
local launcher (:func:`run_local`) starts every attempt as its own ``python -m vigor.experiments.worker``
process with ``cores // jobs`` torch threads, ``jobs`` at a time, so a killed or crashing run ends only
itself; its console output goes to ``OUT/.sweep/logs/<id>.log``.

The states come from the files alone, except that telling ``done`` from ``stale`` resolves the run's config:
only then, and to train, is :mod:`vigor.runner` (the methods and tasks: torch and more) imported. That
comparison reads and checks one ``config.yaml`` per group of runs (:class:`~vigor.experiments.spec.RunGroup`);
the group's other runs compare their file's text with it, so a sweep of thousands of done runs reads in
seconds.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from vigor.config import MAX_CONFIG_BYTES
from vigor.errors import ONE_LINE_ERRORS, RunInterrupted, UserError, writing
from vigor.experiments.records import (
    bookkeeping,
    failure_file,
    flat_id,
    log_file,
    read_failure,
    read_record,
    record_failure,
    record_spec,
)
from vigor.experiments.spec import SweepRun, SweepSpec
from vigor.machine import THREADS_VARIABLE, available_cores, wait_settings
from vigor.runs import LOCK, RunBusy, RunDirectory, holds_lock
from vigor.settings import read_run_config

State = Literal["done", "stale", "running", "failed", "damaged", "resumable", "pending"]
STATES: tuple[State, ...] = ("done", "running", "resumable", "failed", "damaged", "stale", "pending")
#: The states of the runs an attempt starts (a damaged or stale run waits for the user).
TO_DO: tuple[State, ...] = ("pending", "resumable", "failed")
#: The worker's exit status for the outcomes of an attempt that had nothing to do (it is 0 when it trained).
NOTHING_TO_DO = {3: "skipped", 4: "running elsewhere"}
#: How long an attempt waits for a run's lock before it leaves the run to the process holding it: longer
#: than a status test holds it (:func:`is_locked`), far shorter than any training.
LOCK_PATIENCE_S = 1.0
#: The splits of a run's ``summary.json`` that ``vigor sweep status`` and the figures read, and the metrics
#: each split must hold (``vigor.evaluation.split_summary`` writes them for every method).
SUMMARY_SPLITS = ("train", "test")
SUMMARY_METRICS = ("success_rate", "success_rate_per_component")
#: The one list-valued metric of a split (and of its variants): the sorted per-component success rates.
RANKED_METRIC = "success_rate_per_component"
#: The top-level seed line of a ``config.yaml`` (``RunDirectory.write_config``; nested keys are indented).
_SEED_LINE = re.compile(rb"^seed: (\d+)$", re.MULTILINE)


@dataclass(frozen=True)
class RunReport:
    """What ``vigor sweep status`` shows of a run.

    Attributes:
        state: one of :data:`STATES`.
        note: why a run is damaged, failed or stale, or how far a started run got ("" when nothing).
        success: a done run's test success rate (None otherwise, or when it was not finite).
        damaged_result: whether its ``summary.json`` is the damaged file.
    """

    state: State
    note: str = ""
    success: float | None = None
    damaged_result: bool = False


def is_locked(directory: Path) -> bool:
    """Whether another process holds the run's lock (without taking it for longer than the test)."""
    lock = Path(directory) / LOCK
    if not lock.is_file() or holds_lock(directory):  # this process's own attempt (execute) holds it
        return False
    try:
        handle = open(lock, "a")  # noqa: SIM115 - closed below, after the test
    except OSError:  # a lock that cannot be tested is taken as free: the run's own lock refuses a second
        return False  # holder when an attempt starts (RunDirectory.lock), so nothing runs twice
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def run_state(root: Path, run: SweepRun) -> State:
    """The state of ``run`` (module docstring)."""
    return inspect_run(root, run).state


def inspect_run(root: Path, run: SweepRun, detail: bool = False) -> RunReport:
    """The :class:`RunReport` of ``run``: its state (module docstring) and note; with ``detail`` also how
    many iterations a started run logged (the status table shows it; the other callers need not read it)."""
    if is_locked(run.directory):
        return RunReport("running", _logged(run) if detail else "")
    if (run.directory / "summary.json").is_file():
        summary, problem = read_result(run)
        if problem:
            return RunReport("damaged", problem, damaged_result=True)
        if not same_config(RunDirectory(run.directory), run):
            return RunReport("stale", "holds a finished run of another config; remove it to rerun")
        return RunReport("done", success=summary["test"].get("success_rate"))
    failure = failure_file(root, run)
    if failure.is_file():
        record, problem = read_record(failure)
        if problem:
            return RunReport("damaged", problem)
        return RunReport("failed", record["error"].strip().split("\n", 1)[0][:100])
    if (run.directory / "checkpoints" / "state.pt").is_file():
        return RunReport("resumable", _logged(run) if detail else "")
    return RunReport("pending")


def read_result(run: SweepRun) -> tuple[dict[str, Any], str]:
    """``(summary, "")`` of a run's ``summary.json``, or ``({}, problem)`` when it holds no run's results:
    the file unreadable or no JSON mapping (:meth:`RunDirectory.read_summary`), a split of
    :data:`SUMMARY_SPLITS` or a metric of :data:`SUMMARY_METRICS` missing, the success rate no number, or a
    metric neither a finite number nor (:data:`RANKED_METRIC` and its variants) a non-empty list of them (a
    ``null`` is one only where the file lists it under ``non_finite``)."""
    file = run.directory / "summary.json"
    try:
        summary = RunDirectory(run.directory).read_summary()
    except UserError as error:
        return {}, str(error)
    except OSError as error:  # a permission, a folder where the file should be
        return {}, f"{file}: cannot read ({error.strerror or type(error).__name__})"
    flagged = summary.get("non_finite", [])
    flagged = (
        set(flagged) if isinstance(flagged, list) and all(isinstance(p, str) for p in flagged) else set()
    )
    for split in SUMMARY_SPLITS:
        metrics = summary.get(split)
        if not isinstance(metrics, dict) or not all(key in metrics for key in SUMMARY_METRICS):
            return {}, f"{file}: damaged (no {split} split with {' and '.join(SUMMARY_METRICS)})"
        for key, value in metrics.items():
            ranked = key.startswith(RANKED_METRIC)  # and its variants' (``..._mean_weights``)
            if ranked and (not isinstance(value, list) or not value):
                return {}, f"{file}: damaged ({split}.{key} is {_short(value)}, not a list of rates)"
            if not ranked and isinstance(value, list):  # the figures average it over seeds
                return {}, f"{file}: damaged ({split}.{key} is a list, not a number)"
            items = value if isinstance(value, list) else [value]
            for index, item in enumerate(items):
                path = f"{split}.{key}" + (f"[{index}]" if isinstance(value, list) else "")
                if not _finite(item) and not (item is None and path in flagged):
                    return {}, f"{file}: damaged ({path} is {_short(item)}, not a number)"
    return summary, ""


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _logged(run: SweepRun) -> str:
    """``N iterations logged``: the complete rows of ``metrics.csv`` past its header, counted without
    parsing (a status of thousands of runs reads each file once, whatever it holds)."""
    lines = 0
    try:
        with open(run.directory / "metrics.csv", "rb") as handle:
            while chunk := handle.read(1 << 20):
                lines += chunk.count(b"\n")
    except OSError:
        return ""
    return f"{max(lines - 1, 0)} iterations logged"


def same_config(directory: RunDirectory, run: SweepRun) -> bool:
    """Whether the run directory was started with ``run``'s resolved config.

    The first run of a group reads and checks its ``config.yaml`` (:func:`vigor.settings.read_run_config`);
    one that holds the group's config records its text with the seed line masked, and a later run whose
    file has that text and its own seed holds the same config with its seed (a group's runs differ in
    the seed alone), without reading it again. Any other text is read and compared in full.
    """
    text = _masked_config(directory, run)
    group = run.group
    if text is not None and group is not None and text in group.config_texts:
        return True
    expected = run.resolved_values  # a spec that no longer resolves is the spec's error, not the run's
    try:
        same = read_run_config(directory).to_dict() == expected
    except UserError:
        return False
    if same and text is not None and group is not None:
        group.config_texts.add(text)
    return same


def _masked_config(directory: RunDirectory, run: SweepRun) -> bytes | None:
    """``config.yaml`` with its one top-level seed line masked, when that line names ``run``'s seed
    (else None: then only reading it in full tells)."""
    try:
        with open(directory.path / "config.yaml", "rb") as handle:
            text = handle.read(MAX_CONFIG_BYTES + 1)
    except OSError:
        return None
    seeds = _SEED_LINE.findall(text)
    if len(text) > MAX_CONFIG_BYTES or seeds != [str(run.seed).encode()]:
        return None
    return _SEED_LINE.sub(b"seed: *", text)


def states(spec: SweepSpec) -> dict[str, State]:
    """Every run's state by id."""
    return {run_id: report.state for run_id, report in reports(spec, detail=False).items()}


def reports(spec: SweepSpec, detail: bool = True) -> dict[str, RunReport]:
    """Every run's :class:`RunReport` by id (with ``detail``: as the status table shows it)."""
    untouched = _untouched(spec)
    pending = RunReport("pending")
    return {
        run.id: pending if run.id in untouched else inspect_run(spec.out, run, detail) for run in spec.runs
    }


def _untouched(spec: SweepSpec) -> set[str]:
    """The ids of the runs without a run directory or a failure record: pending, known from one listing
    of each variant's folder and of the failure records instead of four tests per run (a fresh sweep of
    10,000 runs reads its states in a few hundredths of a second)."""
    try:
        failed = set(os.listdir(bookkeeping(spec.out) / "failed"))
    except FileNotFoundError:
        failed = set()
    except OSError:  # unreadable, not a folder: each run's own tests tell
        return set()
    listed: dict[Path, set[str] | None] = {}
    untouched = set()
    for run in spec.runs:
        folder = run.directory.parent
        if folder not in listed:
            try:
                listed[folder] = set(os.listdir(folder))
            except FileNotFoundError:
                listed[folder] = set()
            except OSError:  # not a folder, not readable: each run's own tests tell
                listed[folder] = None
        entries = listed[folder]
        if entries is not None and run.directory.name not in entries and f"{flat_id(run)}.json" not in failed:
            untouched.add(run.id)
    return untouched


def execute(root: Path, run: SweepRun) -> str:
    """One attempt at ``run`` in this process: ``skipped`` (done), ``running elsewhere`` (another process
    holds its lock), ``finished`` or ``resumed``.

    The state is read with the run's lock held, so two sweeps (or a sweep and a cluster's job) that both
    listed the run as to do never both train it, and an attempt never starts over a run another one just
    finished. The attempt removes the run's failure record before it trains: a record always describes
    the last attempt (an attempt killed before it could record its own is recorded by the launcher).

    Raises ``UserError`` for a stale directory or the run's own bad input;
    ``RunInterrupted`` when a signal stopped it at a safe point (its checkpoint is then on disk).
    """
    from vigor.runner import read_run_config, train

    directory = RunDirectory(run.directory)
    try:  # the training's own lock of the run is re-entrant: only this acquisition can be busy
        with directory.lock(patience_s=LOCK_PATIENCE_S):
            report = inspect_run(root, run)
            if report.state == "done":
                return "skipped"
            if report.state == "stale":
                raise UserError(
                    f"{run.directory}: holds a finished run of another config; remove it to rerun"
                )
            if report.state == "damaged":
                raise UserError(f"{report.note}; remove it to rerun the run")
            started = (directory.path / "config.yaml").is_file()
            if started and not same_config(directory, run):
                raise UserError(f"{run.directory}: holds a started run of another config; remove it to rerun")
            config = read_run_config(directory) if started else run.config()
            failure = failure_file(root, run)
            with writing(failure):
                failure.unlink(missing_ok=True)
            train(config, directory, resume=started)
            return "resumed" if started else "finished"
    except RunBusy:  # another sweep (or a cluster job) has it: not this attempt's failure
        return "running elsewhere"


def attempt_in_process(root: Path, run: SweepRun) -> str:
    """:func:`execute` with the failure recorded (what a worker process and a Slurm job run)."""
    try:
        return execute(root, run)
    except RunInterrupted:
        raise
    except ONE_LINE_ERRORS as error:  # their message says it all
        record_failure(root, run, str(error))
        raise
    except Exception as error:  # a crash of the run: record it for `vigor sweep status`, then re-raise
        record_failure(root, run, f"{type(error).__name__}: {error}\n{traceback.format_exc()}")
        raise


def todo(spec: SweepSpec, known: dict[str, State] | None = None) -> list[SweepRun]:
    """The runs an attempt has to start (:data:`TO_DO`): all but the done and running ones, and never a
    stale or damaged one; ``known`` are the states already read (:func:`states`)."""
    known = known if known is not None else states(spec)
    return [run for run in spec.runs if known[run.id] in TO_DO]


def worker_command(spec: SweepSpec, run: SweepRun) -> list[str]:
    """The command of one local attempt: ``python -m vigor.experiments.worker SPEC OUT RUN_ID``."""
    return [sys.executable, "-m", "vigor.experiments.worker", str(spec.file), str(spec.out), run.id]


def run_local(
    spec: SweepSpec,
    jobs: int | None = None,
    on_event: Callable[[SweepRun, str], None] | None = None,
) -> dict[str, str]:
    """Run every run still to do, ``jobs`` worker processes at a time (default: the number of cores), each
    with ``cores // jobs`` torch threads (at least one); returns each attempted run's outcome
    (``finished``, ``resumed``, ``failed (...)``, or one of :data:`NOTHING_TO_DO` when another process
    finished the run or holds it) by id."""
    runs = todo(spec)
    record_spec(spec)
    cores = available_cores()
    jobs = max(1, jobs or cores)
    threads = str(max(1, cores // jobs))
    outcomes: dict[str, str] = {}

    def attempt(run: SweepRun) -> None:
        if on_event:
            on_event(run, "started")
        resuming = (run.directory / "config.yaml").is_file()
        earlier = read_failure(
            spec.out, run
        )  # a previous attempt's record, which must not pass for this one's
        log = log_file(spec.out, run)
        with writing(log):
            log.parent.mkdir(parents=True, exist_ok=True)
            handle = log.open("a")
        env = {**os.environ, THREADS_VARIABLE: threads, "MKL_NUM_THREADS": threads}
        env.update(wait_settings(env))
        with handle:
            handle.write(
                f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(worker_command(spec, run))}\n"
            )
            handle.flush()
            returncode = subprocess.run(
                worker_command(spec, run), stdout=handle, stderr=subprocess.STDOUT, env=env, check=False
            ).returncode
        if returncode == 0:
            outcomes[run.id] = "resumed" if resuming else "finished"
        elif returncode in NOTHING_TO_DO:  # another process finished the run, or holds it
            outcomes[run.id] = NOTHING_TO_DO[returncode]
        else:
            if read_failure(spec.out, run) in (None, earlier):  # killed before it recorded anything itself
                record_failure(spec.out, run, f"the worker ended with exit status {returncode}", returncode)
            outcomes[run.id] = f"failed (exit status {returncode})"
        if on_event:
            on_event(run, outcomes[run.id])

    with ThreadPoolExecutor(max_workers=jobs) as pool:  # threads only wait on the worker processes
        list(pool.map(attempt, runs))
    return outcomes


def summaries(spec: SweepSpec, runs: Iterable[SweepRun] | None = None) -> dict[str, dict[str, Any]]:
    """The ``summary.json`` of every done run by id.

    Raises ``UserError`` naming the file of the first damaged result. A figure refuses rather than draws
    without it: the run finished, so calling it "not done" on the figure would be wrong, and a figure
    for a paper drawn without a seed the researcher believes is in it is worse than no figure. A damaged
    failure record only is a run that did not finish, and is missing like any other.
    """
    found = {}
    for run in spec.runs if runs is None else runs:
        report = inspect_run(spec.out, run)
        if report.damaged_result:
            raise UserError(f"{report.note}; rerun the run (remove {run.directory}) or restore the file")
        if report.state == "done":
            found[run.id] = RunDirectory(run.directory).read_summary()
    return found


#: The most runs ``vigor sweep status`` shows as a rich table; above, plain aligned columns.
TABLE_ROWS = 500


def status_row(spec: SweepSpec, run: SweepRun, report: RunReport) -> list[str]:
    """The cells of ``run`` in ``vigor sweep status``: id, state, test success, note (paths under the
    sweep's root shortened to the part below it)."""
    success = "-" if report.state != "done" else "n/a" if report.success is None else f"{report.success:.3f}"
    return [run.id, report.state, success, report.note.replace(f"{spec.out}{os.sep}", "")]


def columns(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """``header`` and ``rows`` as left-aligned columns two spaces apart, a dashed line under the header."""
    widths = [max(len(cell) for cell in column) for column in zip(header, *rows, strict=True)]
    lines = [header, ["-" * width for width in widths], *rows]
    return "\n".join(
        "  ".join(cell.ljust(width) for cell, width in zip(line, widths, strict=True)).rstrip()
        for line in lines
    )
