"""Reading the original VIGOR repository's data files: ``.npy`` files and single-array ``.npz`` archives
(key ``arr_0``), read by the bounded reader (:mod:`vigor.arrays`: size, dtype, shape and finiteness
checked), and checks that the project reproduces the stored
derived arrays. The tasks' importers (``tasks/<name>/original.py``) are built from these.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vigor.arrays import read_single_array
from vigor.errors import UserError

#: Largest allowed difference between the rollout of the stored ProMP weights and the stored rollouts.
#: The shipped planar data agrees to 4.4e-16; a wrong basis (other basis centres) or a wrong weight scale
#: gives errors of order 0.1 rad, so any value in between separates the two, and 1e-9 leaves room for data
#: re-saved in another precision order.
ROLLOUT_TOLERANCE = 1e-9
#: Largest allowed difference of stored derived arrays (paths, descriptors) from the project's own: the
#: original kinematics agree to about 1e-11; an error in the kinematic parameters moves points by
#: millimetres.
DERIVED_TOLERANCE = 1e-8


def read_array(path: Path, pattern: list[int | str] | None = None) -> np.ndarray:
    """A finite float64 array from an ``.npy`` file or a single-array ``.npz`` archive (key ``arr_0``).

    Args:
        path: the file.
        pattern: expected shape; entries are sizes or names (any size, e.g. ``"N"``); ``None`` accepts any.

    Raises:
        UserError: ``"<path>: <problem>"`` when the file is missing, unreadable, not numeric, of another
            shape, empty, larger than the cap or not finite (:mod:`vigor.arrays`, which reads it).
    """
    array = read_single_array(path, str(path), pattern)
    if array.dtype.kind not in "fiu":
        raise UserError(f"{path}: expected a numeric array, got dtype {array.dtype}")
    return np.asarray(array, dtype=np.float64)


def read_contexts(path: Path, context_dim: int, num_demo_contexts: int) -> np.ndarray:
    """``[C_all, c]`` contexts, of which the first ``num_demo_contexts`` have demonstrations."""
    contexts = read_array(path, ["C_all", context_dim])
    if len(contexts) < num_demo_contexts:
        raise UserError(
            f"{path}: has {len(contexts)} contexts, fewer than the {num_demo_contexts} with demonstrations"
        )
    return contexts


def check_rollout(rollout: np.ndarray, stored: np.ndarray, weights_file: Path, angles_file: Path) -> None:
    """Raise when the task's ProMP does not reproduce the stored rollouts: a wrong basis or wrong data."""
    error = float(np.abs(rollout - stored).max())
    if not error <= ROLLOUT_TOLERANCE:  # written this way round so that NaN fails too
        raise UserError(
            f"{weights_file}: the task's ProMP rollout of these weights differs from {angles_file.name} "
            f"by up to {error:.3g} (> {ROLLOUT_TOLERANCE:g}); wrong ProMP basis or mismatched files"
        )


def check_derived(computed: np.ndarray, stored: np.ndarray, file: Path, what: str) -> None:
    """Raise when a stored derived array differs from the project's own computation of it."""
    error = float(np.abs(computed - stored).max())
    if not error <= DERIVED_TOLERANCE:
        raise UserError(
            f"{file}: differs from the project's {what} by up to {error:.3g} (> {DERIVED_TOLERANCE:g}); "
            "mismatched files or another robot model"
        )
