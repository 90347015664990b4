"""Import of the original VIGOR repository's demonstration data into a :class:`DemoDataset`.

The original code keeps each task's data in a folder of ``.npy`` files and single-array ``.npz`` archives.
Each task that has such data declares an importer in its spec (``tasks/<name>/original.py``, which
documents the folder layout); this module runs it, adds the descriptors and validates the result.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vigor.demos.dataset import DemoDataset, compute_descriptors, validate_dataset
from vigor.errors import UserError
from vigor.tasks import TASKS
from vigor.tasks.base import Task


def import_original(directory: str | Path, task: Task, source: str = "promp") -> DemoDataset:
    """Read the original VIGOR data of ``task`` from ``directory``.

    Args:
        directory: the task's data folder of the original repository, e.g.
            ``VIGOR/environments/planar_reacher`` (it holds ``promp_fits/`` and ``raw_demonstrations/``).
        task: the task; its ProMP and descriptor variant are used for the rollouts and descriptors.
        source: one of the importer's sources, e.g. ``"promp"`` (the ProMP fits, the paper's setting) or
            ``"raw"`` (raw demonstrations, the "Raw" ablation; the weights are then the task's ridge fit).

    Returns:
        A validated dataset with ``trajectories [C_demo, N, T, dof]``, ``weights [C_demo, N, D]`` and
        ``descriptors [C_demo, N, T, F]``; ``demo_context_ids = arange(C_demo)``, as in the original code.

    Raises:
        UserError: one line naming the file and the problem (missing folder or file, wrong shape, NaN,
            non-array content, a rollout that does not reproduce the stored one) or an unknown task/source.
    """
    directory = Path(directory)
    if not directory.exists():
        raise UserError(f"{directory}: not found")
    if not directory.is_dir():
        raise UserError(f"{directory}: not a directory (expected the task's data folder)")
    spec = TASKS.get(task.name)
    importer = spec.importer if spec is not None else None
    if importer is None:
        known = ", ".join(name for name in sorted(TASKS) if TASKS[name].importer is not None)
        raise UserError(f"{directory}: no importer for task {task.name!r} (original data of: {known})")
    if source not in importer.sources:
        choices = list(importer.sources)
        raise UserError(f"{directory}: unknown source {source!r} for {task.name}; choose from {choices}")
    imported = importer.load(directory, task, source)
    ids = np.arange(len(imported.trajectories), dtype=np.int64)
    dataset = DemoDataset(
        task=task.name,
        contexts=imported.contexts,
        demo_context_ids=ids,
        trajectories=imported.trajectories,
        weights=imported.weights,
        descriptors=compute_descriptors(task, imported.trajectories, imported.contexts[ids]),
        source=f"original VIGOR data ({imported.folder.name}) from {directory.resolve()}",
        start_position=imported.start_position,
    )
    if imported.start_position is not None:
        task = task.with_start(imported.start_position)
    validate_dataset(dataset, task, str(directory))
    return dataset
