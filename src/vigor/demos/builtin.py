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

from vigor.arrays import MAX_BYTES_VARIABLE, max_bytes
from vigor.demos.dataset import DemoDataset, load_dataset
from vigor.errors import UserError
from vigor.tasks import task_spec
from vigor.tasks.base import ExpertFailure, Task

BUILTIN_SEED = 20221214

_cache: dict[tuple, DemoDataset] = {}


#: ``vigor demos generate``'s largest counts: contexts (the data settings' train + test bounds) and
#: demonstrations in all (the paper's human data has 120; each costs the expert a trajectory optimisation).
MAX_GENERATED_CONTEXTS, MAX_GENERATED_DEMOS = 20_000, 100_000


def check_generated_counts(
    task: Task, contexts: int, demo_contexts: int, demos: int, seed: int | None
) -> None:
    """Refuse, before the expert allocates anything, counts outside the bounds above, a seed numpy cannot
    take, and a dataset larger than a dataset file may hold (:func:`vigor.arrays.max_bytes`, the cap its
    reader applies)."""
    if demo_contexts > contexts or min(contexts, demo_contexts, demos) < 1:
        raise UserError("--demo-contexts must be between 1 and --contexts, --demos at least 1")
    if contexts > MAX_GENERATED_CONTEXTS or demo_contexts * demos > MAX_GENERATED_DEMOS:
        raise UserError(
            f"--contexts {contexts}, --demo-contexts {demo_contexts} x --demos {demos}: at most "
            f"{MAX_GENERATED_CONTEXTS} contexts and {MAX_GENERATED_DEMOS} demonstrations in all"
        )
    if seed is not None and not 0 <= seed < 2**63:
        raise UserError(f"--seed {seed}: must be a non-negative integer below 2^63")
    # float64 trajectories [.., T, dof] and descriptors [.., T, F] of every demonstration, ProMP weights
    per_demo = task.num_steps * (task.promp.num_dof + task.num_features) + task.promp.num_params
    need = 8 * (demo_contexts * demos * per_demo + contexts * task.context_dim)
    if need > (cap := max_bytes()):
        raise UserError(
            f"--demo-contexts {demo_contexts} x --demos {demos}: the dataset would need {need} bytes, more "
            f"than the {cap} a dataset file may hold ({MAX_BYTES_VARIABLE})"
        )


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
        try:  # the experts refuse counts they cannot serve (ValueError) and contexts they cannot solve
            if builtin.contexts_and_demos is not None:
                contexts, demos = builtin.contexts_and_demos(
                    task, num_contexts, num_demo_contexts, demos_per_context, rng
                )
            else:
                contexts = task.sample_contexts(num_contexts, rng)
                demos = task_spec(task.name).expert(
                    task, contexts[:num_demo_contexts], demos_per_context, rng
                )
        except (ValueError, ExpertFailure) as error:
            raise UserError(f"the {task.name} synthetic expert: {error}") from None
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
            generated=True,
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
