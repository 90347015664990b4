"""Built-in synthetic demonstrations: a dataset made on the fly from a task's synthetic expert, so that
``vigor train TASK`` runs with no files. It mirrors the human data's layout (planar: 200 contexts, the
first 12 with 10 demonstrations each) and is the same for every run: it is drawn from a fixed seed,
independent of the run's seed (which only chooses the train/test split). Each task's
``builtin_layout`` gives the numbers of contexts and demonstrations.

Tasks whose expert is slow (the Box Pusher's searches on the simulator) ship the built-in dataset as a
file: a task attribute ``packaged_dataset`` names it in ``vigor/assets``, and ``builtin_dataset(task)``
with no counts given loads it (restricted to the first ``task.builtin_demo_contexts`` demonstration
contexts when the task sets that) instead of generating; explicit counts or seed (what
``vigor demos generate`` passes) generate anew. A task may also replace the default generation (its
``sample_contexts`` then ``expert``) with a method ``builtin_contexts_and_demos(num_contexts,
num_demo_contexts, demos_per_context, rng) -> (contexts, ExpertDemonstrations)``."""

from __future__ import annotations

import numpy as np

from vigor.demos.dataset import DemoDataset, load_dataset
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
    (each count defaults to the task's ``builtin_layout``); the packaged file when the task has one and
    no count or seed is given (module docstring)."""
    packaged = getattr(task, "packaged_dataset", None)
    if packaged is not None and (num_contexts, num_demo_contexts, demos_per_context) == (None,) * 3:
        if seed == BUILTIN_SEED:
            return _packaged(task, packaged)
    default_contexts, default_demo_contexts, default_demos = task.builtin_layout
    num_contexts = default_contexts if num_contexts is None else num_contexts
    num_demo_contexts = default_demo_contexts if num_demo_contexts is None else num_demo_contexts
    demos_per_context = default_demos if demos_per_context is None else demos_per_context
    key = (task.name, task.descriptor, num_contexts, num_demo_contexts, demos_per_context, seed)
    if key not in _cache:
        rng = np.random.default_rng(seed)
        generate = getattr(task, "builtin_contexts_and_demos", None)
        if generate is not None:
            contexts, demos = generate(num_contexts, num_demo_contexts, demos_per_context, rng)
        else:
            contexts = task.sample_contexts(num_contexts, rng)
            demos = task.expert(contexts[:num_demo_contexts], demos_per_context, rng)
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


def _packaged(task: Task, name: str) -> DemoDataset:
    """The task's shipped dataset ``vigor/assets/<name>``, restricted to its first
    ``task.builtin_demo_contexts`` demonstration contexts when the task sets that."""
    from importlib import resources

    key = (task.name, task.descriptor, name)
    if key not in _cache:
        dataset = load_dataset(str(resources.files("vigor") / "assets" / name), task)
        keep = getattr(task, "builtin_demo_contexts", None)
        if keep is not None and keep < len(dataset.demo_context_ids):
            dataset.demo_context_ids = dataset.demo_context_ids[:keep]
            dataset.trajectories = dataset.trajectories[:keep]
            dataset.weights = None if dataset.weights is None else dataset.weights[:keep]
            dataset.descriptors = None if dataset.descriptors is None else dataset.descriptors[:keep]
        _cache[key] = dataset
    return _cache[key]
