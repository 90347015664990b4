"""Reading the original VIGOR repository's data files: ``.npy`` files and single-array ``.npz`` archives
(key ``arr_0``), checked for shape and finiteness, and checks that the project reproduces the stored
derived arrays. The tasks' importers (``tasks/<name>/original.py``) are built from these.
"""

from __future__ import annotations

import pickle
import zipfile
import zlib
from pathlib import Path

import numpy as np

from vigor.errors import UserError

#: Everything np.load and the zip/zlib layers underneath raise on truncated, corrupt or foreign files. A
#: text file ends up in the pickle branch of np.load (ValueError with allow_pickle=False), a zero-byte file
#: raises EOFError, a cut-off zip BadZipFile, a corrupt member zlib.error or BadZipFile (bad CRC).
LOAD_ERRORS = (
    zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, pickle.UnpicklingError, KeyError,
)  # fmt: skip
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
