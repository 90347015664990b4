"""Import of the original repository's Planar Reacher folder (``VIGOR/environments/planar_reacher/``)::

    promp_fits/contexts.npy             (200, 4)          all contexts
    promp_fits/promp_weights.npz        (12, 10, 25)      ProMP parameters, in the project's convention
    promp_fits/angles.npz               (12, 10, 30, 9)   their rollouts (5 angles) + the context (4)
    raw_demonstrations/contexts.npy     (200, 4)          the same contexts
    raw_demonstrations/samples.npz      (12, 10, 30, 5)   raw joint angles of a *different* 10 demos

``source="promp"`` (the paper's setting) imports the ProMP fits, ``source="raw"`` (the paper's "Raw"
ablation) the raw demonstrations, ridge-fitted here. Only the first contexts have demonstrations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vigor.errors import UserError
from vigor.tasks.base import ImportedDemonstrations, OriginalImporter
from vigor.tasks.original_format import check_rollout, read_array, read_contexts
from vigor.tasks.planar_reacher.task import PlanarReacher


def import_planar(directory: Path, task: PlanarReacher, source: str) -> ImportedDemonstrations:
    """The planar folder: ``promp_fits/`` (weights checked against their stored rollouts) or
    ``raw_demonstrations/`` (raw angles, ridge-fitted here); descriptors always from ``task``."""
    dof, steps, context_dim = task.promp.num_dof, task.num_steps, task.context_dim
    if source == "promp":
        folder = directory / "promp_fits"
        weights_file, angles_file = folder / "promp_weights.npz", folder / "angles.npz"
        weights = read_array(weights_file, ["C_demo", "N", task.promp.num_params])
        angles = read_array(angles_file, [len(weights), weights.shape[1], steps, dof + context_dim])
        contexts = read_contexts(folder / "contexts.npy", context_dim, len(weights))
        with np.errstate(over="ignore", invalid="ignore"):  # weights near the float limit: check_rollout
            trajectories = task.promp.rollout(weights)  # refuses their overflowing rollout
        check_rollout(trajectories, angles[..., :dof], weights_file, angles_file)
        # The angles file repeats each step's context: it pins down which context each demo belongs to,
        # so the contexts file and the demo_context_ids = arange(C_demo) convention are checked too.
        stored_contexts = angles[..., dof:]
        if not np.allclose(stored_contexts, contexts[: len(weights), None, None, :], rtol=0.0, atol=1e-12):
            raise UserError(
                f"{angles_file}: its context features differ from the first {len(weights)} rows of "
                f"{folder / 'contexts.npy'} (files from different datasets?)"
            )
    else:
        folder = directory / "raw_demonstrations"
        # Despite the name, raw_demonstrations/promp_weights.npz is the same raw angles.
        trajectories = read_array(folder / "samples.npz", ["C_demo", "N", steps, dof])
        contexts = read_contexts(folder / "contexts.npy", context_dim, len(trajectories))
        samples = folder / "samples.npz"
        with np.errstate(over="ignore", invalid="ignore"):  # angles near the float limit: refused below
            weights = task.promp.fit(trajectories, ridge=1e-6)
        if not np.isfinite(weights).all():
            raise UserError(f"{samples}: angles too large for a ProMP fit (its weights overflow)")
    return ImportedDemonstrations(contexts, trajectories, weights, folder)


IMPORTER = OriginalImporter(sources=("promp", "raw"), load=import_planar)
