"""Built-in synthetic demonstrations: a dataset made on the fly from a task's synthetic expert, so that
``vigor train TASK`` runs with no files. It mirrors the human data's layout (planar: 200 contexts, the
first 12 with 10 demonstrations each) and is the same for every run: it is drawn from a fixed seed,
independent of the run's seed (which only chooses the train/test split). Each task's
``builtin_layout`` gives the numbers of contexts and demonstrations."""

from __future__ import annotations

import numpy as np

from vigor.demos.dataset import DemoDataset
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
    (each count defaults to the task's ``builtin_layout``)."""
    default_contexts, default_demo_contexts, default_demos = task.builtin_layout
    num_contexts = default_contexts if num_contexts is None else num_contexts
    num_demo_contexts = default_demo_contexts if num_demo_contexts is None else num_demo_contexts
    demos_per_context = default_demos if demos_per_context is None else demos_per_context
    key = (task.name, task.descriptor, num_contexts, num_demo_contexts, demos_per_context, seed)
    if key not in _cache:
        rng = np.random.default_rng(seed)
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
