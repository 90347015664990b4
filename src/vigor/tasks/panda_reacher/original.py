"""Import of the original repository's Panda Reacher folder (``VIGOR/environments/panda_reacher/``; only
ProMP fits exist, the raw demonstrations were never published)::

    promp_fits/contexts.npy             (101, 2, 3)       all contexts: two sphere centres each
    promp_fits/promp_weights.npz        (6, 10, 48)       ProMP parameters of the first 6 contexts' demos
    promp_fits/joint.npz                (6, 10, 50, 6)    their rollouts (joints 1-6)
    promp_fits/cartesian.npz            (6, 10, 50, 3)    the grasp-target path of each rollout
    promp_fits/geometric.npz            (6, 10, 50, 4)    the geometric descriptors
    promp_fits/start_position.npy       (6,)              the start configuration the rollouts add

Every stored derived array is checked against the project's own ProMP, kinematics and descriptors, so an
import that succeeds is the same data the original code learned from.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vigor.errors import UserError
from vigor.tasks.base import ImportedDemonstrations, OriginalImporter
from vigor.tasks.original_format import check_derived, check_rollout, read_array
from vigor.tasks.panda_reacher.task import PandaReacher


def import_panda(directory: Path, task: PandaReacher, source: str) -> ImportedDemonstrations:
    """The Panda ``promp_fits/`` folder: weights checked against the stored joint rollouts, grasp-target
    paths and geometric descriptors. The rollouts start from the folder's own start configuration (the
    task's default is its 5-digit rounding), which the dataset keeps."""
    folder = directory / "promp_fits"
    steps, dof = task.num_steps, task.promp.num_dof
    start = read_array(folder / "start_position.npy", [dof])
    task = task.with_start(start)
    weights_file = folder / "promp_weights.npz"
    weights = read_array(weights_file, ["C_demo", "N", task.promp.num_params])
    C, N = weights.shape[:2]
    contexts_file = folder / "contexts.npy"
    raw_contexts = read_array(contexts_file, ["C_all", 2, 3])
    contexts = raw_contexts.reshape(len(raw_contexts), task.context_dim)
    if len(contexts) < C:
        raise UserError(
            f"{contexts_file}: has {len(contexts)} contexts, fewer than the {C} with demonstrations"
        )
    joint_file = folder / "joint.npz"
    with np.errstate(over="ignore", invalid="ignore"):  # weights near the float limit: check_rollout
        trajectories = task.promp.rollout(weights)  # refuses their overflowing rollout
    check_rollout(trajectories, read_array(joint_file, [C, N, steps, dof]), weights_file, joint_file)
    flat = trajectories.reshape(C * N, steps, dof)
    cartesian_file = folder / "cartesian.npz"
    cartesian = read_array(cartesian_file, [C, N, steps, 3])
    check_derived(
        task.end_effector_path(flat).numpy(),
        cartesian.reshape(C * N, steps, 3),
        cartesian_file,
        "grasp-target path of the rollouts",
    )
    geometric_file = folder / "geometric.npz"
    geometric = read_array(geometric_file, [C, N, steps, 4])
    demo_contexts = np.repeat(contexts[:C], N, axis=0)
    check_derived(
        type(task)("geometric").with_start(start).descriptors(flat, demo_contexts).numpy(),
        geometric.reshape(C * N, steps, 4),
        geometric_file,
        "geometric descriptors of the rollouts in the first contexts",
    )
    return ImportedDemonstrations(contexts, trajectories, weights, folder, start_position=start)


IMPORTER = OriginalImporter(sources=("promp",), load=import_panda)
