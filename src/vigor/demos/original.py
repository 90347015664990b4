"""Import of the original VIGOR repository's demonstration data into a :class:`DemoDataset`.

The original code keeps each task's data in a folder of ``.npy`` files and single-array ``.npz`` archives
(key ``arr_0``), see ``../shared/reference/vigor-reference-spec.md`` section 5. Only the first few contexts
of a task have demonstrations; the others are train/test contexts without them.

Planar Reacher (``VIGOR/environments/planar_reacher/``)::

    promp_fits/contexts.npy             (200, 4)          all contexts
    promp_fits/promp_weights.npz        (12, 10, 25)      ProMP parameters, in the project's convention
    promp_fits/angles.npz               (12, 10, 30, 9)   their rollouts (5 angles) + the context (4)
    raw_demonstrations/contexts.npy     (200, 4)          the same contexts
    raw_demonstrations/samples.npz      (12, 10, 30, 5)   raw joint angles of a *different* 10 demos

``source="promp"`` (the paper's setting) imports the ProMP fits, ``source="raw"`` (the paper's "Raw"
ablation) the raw demonstrations.

Panda Reacher (``VIGOR/environments/panda_reacher/``; only ProMP fits exist, the raw demonstrations were
never published)::

    promp_fits/contexts.npy             (101, 2, 3)       all contexts: two sphere centres each
    promp_fits/promp_weights.npz        (6, 10, 48)       ProMP parameters of the first 6 contexts' demos
    promp_fits/joint.npz                (6, 10, 50, 6)    their rollouts (joints 1-6)
    promp_fits/cartesian.npz            (6, 10, 50, 3)    the grasp-target path of each rollout
    promp_fits/geometric.npz            (6, 10, 50, 4)    the geometric descriptors
    promp_fits/start_position.npy       (6,)              the start configuration the rollouts add

Every stored derived array is checked against the project's own ProMP, kinematics and descriptors, so
an import that succeeds is the same data the original code learned from. Each task has one
:class:`OriginalImporter` in :data:`IMPORTERS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vigor.demos.dataset import LOAD_ERRORS, DemoDataset, compute_descriptors, validate_dataset
from vigor.errors import UserError
from vigor.tasks.base import Task

#: Largest allowed difference between the rollout of the stored ProMP weights and the stored rollouts.
#: The shipped planar data agrees to 4.4e-16; a wrong basis (e.g. mp_lib HEAD's +0.01 centres instead of
#: the -0.01 that made the data) or a wrong weight scale gives errors of order 0.1 rad, so any value in
#: between separates the two, and 1e-9 leaves room for data re-saved in another precision order.
ROLLOUT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class OriginalImporter:
    """How to read one task's folder of the original repository.

    Attributes:
        sources: the data sources the folder offers (e.g. ``("promp", "raw")``), the first being the default.
        load: ``load(directory, task, source) -> DemoDataset``; raises ``UserError`` on bad files.
    """

    sources: tuple[str, ...]
    load: Callable[[Path, Task, str], DemoDataset]


# ------------------------------------------------------------------------------------------ public API
def import_original(directory: str | Path, task: Task, source: str = "promp") -> DemoDataset:
    """Read the original VIGOR data of ``task`` from ``directory``.

    Args:
        directory: the task's data folder of the original repository, e.g.
            ``VIGOR/environments/planar_reacher`` (it holds ``promp_fits/`` and ``raw_demonstrations/``).
        task: the task; its ProMP and descriptor variant are used for the rollouts and descriptors.
        source: ``"promp"`` (the ProMP fits, the paper's setting) or ``"raw"`` (raw demonstrations, the "Raw"
            ablation; the weights are then the task's ridge fit of them).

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
    importer = IMPORTERS.get(task.name)
    if importer is None:
        known = ", ".join(sorted(IMPORTERS))
        raise UserError(f"{directory}: no importer for task {task.name!r} (original data of: {known})")
    if source not in importer.sources:
        choices = list(importer.sources)
        raise UserError(f"{directory}: unknown source {source!r} for {task.name}; choose from {choices}")
    dataset = importer.load(directory, task, source)
    # A safety net for importers added later: whatever they assemble must be a valid dataset of the task.
    validate_dataset(dataset, task, str(directory))
    return dataset


# ------------------------------------------------------------------------------------- planar reacher
def _import_planar(directory: Path, task: Task, source: str) -> DemoDataset:
    """The planar folder: ``promp_fits/`` (weights checked against their stored rollouts) or
    ``raw_demonstrations/`` (raw angles, ridge-fitted here); descriptors always from ``task``."""
    dof, steps, context_dim = task.promp.num_dof, task.num_steps, task.context_dim
    if source == "promp":
        folder = directory / "promp_fits"
        weights_file, angles_file = folder / "promp_weights.npz", folder / "angles.npz"
        weights = read_array(weights_file, ["C_demo", "N", task.promp.num_params])
        angles = read_array(angles_file, [len(weights), weights.shape[1], steps, dof + context_dim])
        contexts = _read_contexts(folder / "contexts.npy", context_dim, len(weights))
        trajectories = task.promp.rollout(weights)
        _check_rollout(trajectories, angles[..., :dof], weights_file, angles_file)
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
        # Despite the name, raw_demonstrations/promp_weights.npz is the same raw angles (spec pitfall 15).
        trajectories = read_array(folder / "samples.npz", ["C_demo", "N", steps, dof])
        contexts = _read_contexts(folder / "contexts.npy", context_dim, len(trajectories))
        weights = task.promp.fit(trajectories, ridge=1e-6)
    return _dataset(task, contexts, trajectories, weights, folder, directory)


# -------------------------------------------------------------------------------------- panda reacher
#: Largest allowed difference of the stored grasp-target paths and descriptors from the project's own
#: kinematics: the reference spec measured 6e-12 for the original chain; an error in the kinematic
#: parameters moves the grasp target by millimetres.
DERIVED_TOLERANCE = 1e-8


def _import_panda(directory: Path, task: Task, source: str) -> DemoDataset:
    """The Panda ``promp_fits/`` folder: weights checked against the stored joint rollouts, grasp-target
    paths and geometric descriptors; the stored start configuration must be the task's."""
    folder = directory / "promp_fits"
    steps, dof = task.num_steps, task.promp.num_dof
    start_file = folder / "start_position.npy"
    start = read_array(start_file, [dof])
    if not np.allclose(start, task.promp.start_position, rtol=0.0, atol=1e-9):
        raise UserError(
            f"{start_file}: start configuration {np.round(start, 5).tolist()} differs from the task's "
            f"{np.round(task.promp.start_position, 5).tolist()}"
        )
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
    trajectories = task.promp.rollout(weights)
    _check_rollout(trajectories, read_array(joint_file, [C, N, steps, dof]), weights_file, joint_file)
    flat = trajectories.reshape(C * N, steps, dof)
    cartesian_file = folder / "cartesian.npz"
    cartesian = read_array(cartesian_file, [C, N, steps, 3])
    _check_derived(
        task.end_effector_path(flat).numpy(),
        cartesian.reshape(C * N, steps, 3),
        cartesian_file,
        "grasp-target path of the rollouts",
    )
    geometric_file = folder / "geometric.npz"
    geometric = read_array(geometric_file, [C, N, steps, 4])
    demo_contexts = np.repeat(contexts[:C], N, axis=0)
    _check_derived(
        type(task)("geometric").descriptors(flat, demo_contexts).numpy(),
        geometric.reshape(C * N, steps, 4),
        geometric_file,
        "geometric descriptors of the rollouts in the first contexts",
    )
    return _dataset(task, contexts, trajectories, weights, folder, directory)


def _check_derived(computed: np.ndarray, stored: np.ndarray, file: Path, what: str) -> None:
    error = float(np.abs(computed - stored).max())
    if not error <= DERIVED_TOLERANCE:
        raise UserError(
            f"{file}: differs from the project's {what} by up to {error:.3g} (> {DERIVED_TOLERANCE:g}); "
            "mismatched files or another robot model"
        )


#: Task name -> importer of its original data folder.
IMPORTERS: dict[str, OriginalImporter] = {
    "planar-reacher": OriginalImporter(sources=("promp", "raw"), load=_import_planar),
    "panda-reacher": OriginalImporter(sources=("promp",), load=_import_panda),
}


def _dataset(
    task: Task,
    contexts: np.ndarray,
    trajectories: np.ndarray,
    weights: np.ndarray,
    folder: Path,
    directory: Path,
) -> DemoDataset:
    """The imported dataset: the first ``len(trajectories)`` contexts have the demonstrations (the
    original convention), descriptors always computed by ``task``."""
    ids = np.arange(len(trajectories), dtype=np.int64)
    return DemoDataset(
        task=task.name,
        contexts=contexts,
        demo_context_ids=ids,
        trajectories=trajectories,
        weights=weights,
        descriptors=compute_descriptors(task, trajectories, contexts[ids]),
        source=f"original VIGOR data ({folder.name}) from {directory.resolve()}",
    )


# --------------------------------------------------------------------------------------------- helpers
def read_array(path: Path, pattern: list[int | str] | None = None) -> np.ndarray:
    """A finite float64 array from an ``.npy`` file or a single-array ``.npz`` archive (key ``arr_0``).

    Args:
        path: the file.
        pattern: expected shape; entries are sizes or names (any size, e.g. ``"N"``); ``None`` accepts any.

    Raises:
        UserError: ``"<path>: <problem>"`` when the file is missing, unreadable, not numeric, of another
            shape or not finite.
    """
    if not path.is_file():
        raise UserError(f"{path}: not found" if not path.exists() else f"{path}: not a file")
    invalid = f"{path}: not a valid {path.suffix or 'numpy'} file (truncated or wrong format)"
    try:
        loaded = np.load(path, allow_pickle=False)
        if isinstance(loaded, np.lib.npyio.NpzFile):
            with loaded:
                if "arr_0" not in loaded.files:
                    present = ", ".join(loaded.files) or "no arrays"
                    raise UserError(f"{path}: missing key 'arr_0' (has {present})")
                array = loaded["arr_0"]
        else:
            array = loaded
    except UserError:
        raise
    except ValueError as error:
        # "Object arrays cannot be loaded ..." is a real .npy of Python objects; anything else that is not a
        # numpy file (text, say) lands in np.load's pickle branch and is reported as malformed.
        if "Object arrays" in str(error):
            raise UserError(f"{path}: holds pickled Python objects, not a numeric array") from None
        raise UserError(invalid) from None
    except LOAD_ERRORS:
        raise UserError(invalid) from None
    if array.dtype.kind not in "fiu":
        raise UserError(f"{path}: expected a numeric array, got dtype {array.dtype}")
    if pattern is not None and (
        array.ndim != len(pattern)
        or any(
            isinstance(want, int) and size != want for size, want in zip(array.shape, pattern, strict=True)
        )
    ):
        expected = ", ".join(str(entry) for entry in pattern)
        raise UserError(f"{path}: has shape {list(array.shape)}, expected [{expected}]")
    if not np.isfinite(array).all():
        raise UserError(f"{path}: contains NaN or infinite values")
    return np.asarray(array, dtype=np.float64)


def _read_contexts(path: Path, context_dim: int, num_demo_contexts: int) -> np.ndarray:
    """``[C_all, c]`` contexts, of which the first ``num_demo_contexts`` have demonstrations."""
    contexts = read_array(path, ["C_all", context_dim])
    if len(contexts) < num_demo_contexts:
        raise UserError(
            f"{path}: has {len(contexts)} contexts, fewer than the {num_demo_contexts} with demonstrations"
        )
    return contexts


def _check_rollout(rollout: np.ndarray, stored: np.ndarray, weights_file: Path, angles_file: Path) -> None:
    """Raise when the task's ProMP does not reproduce the stored rollouts: a wrong basis or wrong data."""
    error = float(np.abs(rollout - stored).max())
    if not error <= ROLLOUT_TOLERANCE:  # written this way round so that NaN fails too
        raise UserError(
            f"{weights_file}: the task's ProMP rollout of these weights differs from {angles_file.name} "
            f"by up to {error:.3g} (> {ROLLOUT_TOLERANCE:g}); wrong ProMP basis or mismatched files"
        )
