"""What ``vigor train``, ``vigor evaluate`` and ``vigor plot`` do, as library functions.

Config resolution, in order (later wins): each section's dataclass defaults, the task's data layout
(``vigor/tasks/<task>/configs/data.yaml``: the ``data`` section every method of the task shares), the task's
packaged config of the method (``configs/<method>.yaml``: the paper's tables; it holds no ``data``), a user
``--config`` file, the ``--set`` overrides and the explicit flags (``--seed``, ``--iterations``). Every value
is checked when it is set and the method's own checks run once the config is complete, so bad settings
fail before any work starts. The resolved config is saved as ``config.yaml`` in every run directory.

Example::

    from vigor.runner import resolve_config, train
    config = resolve_config("planar-reacher", "vigor", overrides=["policy.num_components=3"], seed=1)
    summary = train(config, "runs/planar-s1")
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from vigor.config import Config, apply_overrides, build_config, check_sections, parse_set, read_yaml
from vigor.demos import load_demos
from vigor.demos.split import ExperimentData, split_data
from vigor.errors import UserError
from vigor.evaluation import PolicyEvaluation
from vigor.methods import method_class
from vigor.methods.driver import Method, ProgressCallback, evaluate_checkpoint
from vigor.methods.driver import train as run_method
from vigor.runs import RunDirectory
from vigor.runtime import available_memory_bytes, resident_bytes
from vigor.tasks import get_task, task_spec
from vigor.tasks.base import Task


def packaged_config(task: str, method: str) -> Path | None:
    """The task's packaged config file of ``method`` (None when the task ships none: then every section's
    defaults apply, which are the Planar Reacher's paper values)."""
    return task_spec(task).config_file(method)


def packaged_layers(task: str, method: str) -> list[tuple[dict[str, Any], str]]:
    """The task's data layout, then its packaged config of ``method``, each with its source for error
    messages. The layout holds only the ``data`` section and a method's config none, so that every method
    of a task sees the same train/test split for a seed (``--config`` or ``--set`` may still change it)."""
    spec, layers = task_spec(task), []
    data, packaged = spec.data_file(), packaged_config(task, method)
    if data is not None:
        values, where = read_yaml(data), f"packaged {task}/configs/{data.name}"
        if set(values) - {"data"}:
            raise UserError(
                f"{where}: holds only the data section, not {', '.join(sorted(set(values) - {'data'}))}"
            )
        layers.append((values, where))
    if packaged is not None:
        values, where = read_yaml(packaged), f"packaged {task}/configs/{packaged.name}"
        if "data" in values:
            raise UserError(
                f"{where}: a method's config holds no data section (the task's is configs/data.yaml)"
            )
        layers.append((values, where))
    return layers


def resolve_config(
    task: str,
    method: str = "vigor",
    config_file: Path | str | None = None,
    overrides: list[str] | None = None,
    **flags: Any,
) -> Config:
    """The resolved config of a run of ``method`` on ``task`` (module docstring); ``UserError`` naming
    the source and key of the first bad value."""
    sections = method_class(method).sections
    layers = packaged_layers(task, method)
    if config_file is not None:
        layers.append((read_yaml(Path(config_file)), str(config_file)))
    layers.append((parse_set(overrides or []), "--set"))
    layers.append(({k: v for k, v in flags.items() if v is not None}, "command line"))
    config = build_config(task, method, sections, layers)
    check_config(config, "settings")
    return config


def check_config(config: Config, source: str) -> None:
    """The checks between fields and against the task (descriptor variant, surrogate samples, ...)."""
    check_sections(config, source)
    method_class(config.method).check_config(config, get_task(config.task, config.descriptor))


def read_run_config(run: RunDirectory) -> Config:
    """The resolved config a run directory was started with."""
    values = run.read_config_values()
    where = str(run.path / "config.yaml")
    task, method = values.get("task"), values.get("method")
    if not isinstance(task, str) or not isinstance(method, str):
        raise run.damaged("config.yaml", "names no task and method")
    values = {k: v for k, v in values.items() if k != "vigor_version"}
    sections = method_class(method).sections
    config = build_config(task_spec(task).name, method, sections, [(values, where)])
    check_config(config, where)
    return config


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
    with run.lock():
        if not resume:
            run.write_config(config)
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
    splits = evaluate_checkpoint(method_class(config.method)(config, task, data), run)
    return config, task, data, splits
