"""Built-in synthetic demonstrations: the dataset ``--demos builtin`` stands for, so that ``vigor train
TASK`` runs with no files.

It is described by the task spec's :class:`~vigor.tasks.base.BuiltinData`: generated from the task's
synthetic expert with a fixed seed (independent of the run's seed, which only chooses the train/test
split), mirroring the original data's layout (planar: 200 contexts, the first 12 with 10 demonstrations
each), or, for tasks whose expert is slow, loaded from the file the task ships. Explicit counts or another
seed (what ``vigor demos generate`` passes) always generate anew.
"""

from __future__ import annotations

import numpy as np

from vigor.demos.dataset import DemoDataset, load_dataset
from vigor.tasks import task_spec
from vigor.tasks.base import Task

BUILTIN_SEED = 20221214

_cache: dict[tuple, DemoDataset] = {}


def builtin_dataset(
    task: Task,
    num_contexts: int | None = None,
    num_demo_contexts: int | None = None,
    demos_per_context: int | None = None,
    seed: int = BUILTIN_SEED,
) -> DemoDataset:
    """Contexts ``[num_contexts, c]`` and synthetic demonstrations for the first ``num_demo_contexts``
    (each count defaults to the spec's ``builtin.layout``); the packaged file when the task ships one and
    no count or seed is given (module docstring)."""
    builtin = task_spec(task.name).builtin
    counts = (num_contexts, num_demo_contexts, demos_per_context)
    if builtin.packaged is not None and counts == (None, None, None) and seed == BUILTIN_SEED:
        return _packaged(task)
    num_contexts, num_demo_contexts, demos_per_context = (
        default if given is None else given for given, default in zip(counts, builtin.layout, strict=True)
    )
    key = (task.name, task.descriptor, num_contexts, num_demo_contexts, demos_per_context, seed)
    if key not in _cache:
        rng = np.random.default_rng(seed)
        if builtin.contexts_and_demos is not None:
            contexts, demos = builtin.contexts_and_demos(
                task, num_contexts, num_demo_contexts, demos_per_context, rng
            )
        else:
            contexts = task.sample_contexts(num_contexts, rng)
            demos = task_spec(task.name).expert(task, contexts[:num_demo_contexts], demos_per_context, rng)
        flat = demos.trajectories.reshape(-1, *demos.trajectories.shape[2:])
        descriptors = task.descriptors(flat, np.repeat(contexts[:num_demo_contexts], demos_per_context, 0))
        _cache[key] = DemoDataset(
            task=task.name,
            contexts=contexts,
            demo_context_ids=np.arange(num_demo_contexts),
            trajectories=demos.trajectories,
            weights=demos.weights,
            descriptors=descriptors.numpy().reshape(*demos.trajectories.shape[:3], -1),
            source=f"vigor synthetic expert for {task.name} (seed {seed})",
        )
    return _cache[key]


def _packaged(task: Task) -> DemoDataset:
    """The task's shipped dataset, restricted to its first ``packaged_demo_contexts`` demonstration
    contexts when the spec sets that."""
    builtin = task_spec(task.name).builtin
    key = (task.name, task.descriptor, str(builtin.packaged))
    if key not in _cache:
        dataset = load_dataset(str(builtin.packaged), task)
        keep = builtin.packaged_demo_contexts
        if keep is not None and keep < len(dataset.demo_context_ids):
            dataset.demo_context_ids = dataset.demo_context_ids[:keep]
            dataset.trajectories = dataset.trajectories[:keep]
            dataset.weights = None if dataset.weights is None else dataset.weights[:keep]
            dataset.descriptors = None if dataset.descriptors is None else dataset.descriptors[:keep]
        _cache[key] = dataset
    return _cache[key]
