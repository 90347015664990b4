"""What ``vigor train``, ``vigor evaluate`` and ``vigor plot`` do, as library functions; the config
resolution they start from is :mod:`vigor.settings`' (re-exported here: :func:`resolve_config`,
:func:`read_run_config`).

Example::

    from vigor.runner import resolve_config, train
    config = resolve_config("planar-reacher", "vigor", overrides=["policy.num_components=3"], seed=1)
    summary = train(config, "runs/planar-s1")
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from vigor.config import Config, apply_overrides
from vigor.demos import load_demos
from vigor.demos.dataset import DemoDataset, load_dataset
from vigor.demos.split import ExperimentData, split_data
from vigor.errors import UserError
from vigor.evaluation import PolicyEvaluation, evaluate_expert
from vigor.methods import method_class
from vigor.methods.driver import Method, ProgressCallback, evaluate_checkpoint
from vigor.methods.driver import train as run_method
from vigor.plots import plot_demonstrations
from vigor.runs import RunDirectory
from vigor.runtime import available_memory_bytes, resident_bytes
from vigor.settings import read_run_config, resolve_config
from vigor.tasks import get_task, task_spec
from vigor.tasks.base import Task


def prepare(config: Config) -> tuple[Task, ExperimentData]:
    """The task and the run's data (train/test split of the demonstrations) of a resolved config."""
    task = get_task(config.task, config.descriptor)
    dataset = load_demos(config.data.demos, task)
    if dataset.start_position is not None:  # the dataset's rollouts start from its own configuration
        task = task.with_start(dataset.start_position)
    source = "built-in demonstrations" if config.data.demos == "builtin" else config.data.demos
    return task, split_data(config, task, dataset, source)


def train(
    config: Config,
    run: RunDirectory | Path | str,
    resume: bool = False,
    progress: ProgressCallback | None = None,
    max_memory_gib: float | None = None,
) -> dict[str, Any]:
    """Train ``config.method`` on ``config.task``, writing the run directory ``run``; returns the summary.

    With ``resume``, continue the run from its last checkpoint (``config`` is the run's own, see
    :func:`read_run_config`). The run may use ``max_memory_gib`` (:func:`memory_limit_bytes`): refused
    before it starts when its estimate is larger, stopped with its checkpoint when its peak passes it.
    """
    run = run if isinstance(run, RunDirectory) else RunDirectory(run)
    task, data = prepare(config)
    method = method_class(config.method)(config, task, data)
    limit = memory_limit_bytes(max_memory_gib)
    check_memory(method, limit)
    return run_method(method, run, resume=resume, progress=progress, memory_limit=limit)


#: The memory limit of every run when ``--max-memory`` is not given (GiB; for sweeps and Slurm jobs, which
#: inherit it); without either, :data:`DEFAULT_MEMORY_FRACTION` of the memory available at the start.
MAX_MEMORY_VARIABLE = "VIGOR_MAX_MEMORY_GIB"
DEFAULT_MEMORY_FRACTION = 0.8


def memory_limit_bytes(max_memory_gib: float | None = None) -> int | None:
    """The run's memory limit in bytes: ``max_memory_gib`` (``--max-memory``), else
    ``VIGOR_MAX_MEMORY_GIB``, else 80 % of the available memory (None when that is unknown)."""
    where = "--max-memory"
    if max_memory_gib is None and os.environ.get(MAX_MEMORY_VARIABLE, "").strip():
        where, text = MAX_MEMORY_VARIABLE, os.environ[MAX_MEMORY_VARIABLE].strip()
        try:
            max_memory_gib = float(text)
        except ValueError:
            raise UserError(f"{where}: expected a number of GiB, got {text[:40]!r}") from None
    if max_memory_gib is not None:
        if not 0 < max_memory_gib < 2**20:
            raise UserError(f"{where}: {max_memory_gib} GiB; give a positive number of GiB below 2^20")
        return int(max_memory_gib * 2**30)
    available = available_memory_bytes()
    return None if available is None else int(DEFAULT_MEMORY_FRACTION * available)


def estimated_peak_bytes(method: Method) -> int:
    """The run's estimated peak resident memory: what the process holds now (interpreter, libraries, the
    data) plus the method's own estimate of its working memory (:meth:`Method.memory_bytes`)."""
    return resident_bytes() + method.memory_bytes()


def check_memory(method: Method, limit: int | None) -> None:
    """Refuse a run whose estimated peak memory exceeds ``limit`` (bytes)."""
    needed = estimated_peak_bytes(method)
    if limit is not None and needed > limit:
        config = method.config
        raise UserError(
            f"{config.task}/{config.method}: needs about {needed / 2**30:.1f} GiB, more than the "
            f"{limit / 2**30:.1f} GiB it may use (--max-memory, default {DEFAULT_MEMORY_FRACTION:.0%} of the "
            "memory available); use fewer samples, components or contexts (e.g. --set "
            "policy.samples_per_component=...)"
        )


def evaluate_run(
    run: RunDirectory, samples: int | None = None
) -> tuple[Config, Task, ExperimentData, dict[str, PolicyEvaluation]]:
    """Re-evaluate the policies of a run's last checkpoint (optionally with ``samples`` per component),
    with the evaluation generator of the iteration that produced them."""
    config = read_run_config(run)
    if samples is not None:  # checked like the setting it overrides
        apply_overrides(config, {"evaluation": {"samples_per_component": samples}}, "--samples")
    task, data = prepare(config)
    method = method_class(config.method)(config, task, data)
    check_memory(method, memory_limit_bytes())  # --samples may ask for more than the run itself used
    splits = evaluate_checkpoint(method, run)
    return config, task, data, splits


__all__ = [
    "DEFAULT_MEMORY_FRACTION", "MAX_MEMORY_VARIABLE", "check_memory", "estimated_peak_bytes", "evaluate_run",
    "memory_limit_bytes", "prepare", "read_run_config", "resolve_config", "train",
]  # fmt: skip


def describe_dataset(file: Path | str) -> tuple[DemoDataset, Task, list[tuple[str, str]]]:
    """The dataset in ``file``, its task, and what ``vigor demos show`` tabulates of it: the source, the
    shapes and the experts' metrics (``(field, value)`` rows). Descriptors of another variant than the
    task's default load, as ``vigor train`` takes them (it drops them: :func:`vigor.demos.load_demos`)."""
    task = get_task(load_dataset(file).task)
    dataset = load_dataset(file, task, check_descriptor_features=False)
    rows = [
        ("source", dataset.source),
        ("contexts", str(list(dataset.contexts.shape))),
        ("contexts with demonstrations", str(len(dataset.demo_context_ids))),
    ]
    for name in ("trajectories", "weights", "descriptors"):
        value = getattr(dataset, name)
        rows.append((name, "-" if value is None else str(list(value.shape))))
    for key, value in evaluate_expert(task, dataset.trajectories, dataset.demo_contexts).items():
        rows.append((f"expert {key}", f"{value:.4f}"))
    return dataset, task, rows


def plot_dataset(dataset: DemoDataset, task: Task, file: Path | str) -> None:
    """Draw the end-effector paths of every demonstration of ``dataset`` into ``file`` (``demos show``)."""
    flat = dataset.trajectories.reshape(-1, *dataset.trajectories.shape[2:])
    paths = task.end_effector_path(flat).numpy().reshape(*dataset.trajectories.shape[:2], task.num_steps, -1)
    title = f"{dataset.task}: {dataset.source}"
    plot_demonstrations(task_spec(dataset.task), task, paths, dataset.demo_contexts, Path(file), title=title)


def summary_table(summary: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The columns and rows of the table ``vigor train`` prints of a ``summary.json``: per split (train,
    test, experts) the success rate, the task's headline metrics and the distinct solutions."""
    headline = ("success_rate", *get_task(summary["task"]).headline_metrics, "distinct_solutions")
    keys = [key for key in headline if any(key in summary.get(split, {}) for split in ("train", "test"))]
    rows = [
        [split, *(f"{summary[split][k]:.3f}" if k in summary[split] else "-" for k in keys)]
        for split in ("train", "test", "expert")
        if split in summary
    ]
    return keys, rows
