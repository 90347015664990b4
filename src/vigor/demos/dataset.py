"""The demonstration dataset file (``.npz``): load, save and validate.

A dataset holds, for ``C_demo`` demonstration contexts with ``N`` demonstrations each, the trajectories as
demonstrated ``[C_demo, N, T, dof]``, optionally their ProMP parameters ``[C_demo, N, D]`` and descriptors
``[C_demo, N, T, F]``, plus *all* contexts of the task ``[C_all, c]`` (train and test contexts are drawn from
these) and the indices ``demo_context_ids [C_demo]`` of the contexts that have demonstrations.

The file is a plain ``np.savez_compressed`` archive (strings as 0-d unicode arrays, no pickled objects) so
that it loads with ``allow_pickle=False`` and from any language with an npz reader. Keys:

=================== ============================ ==========================================
key                 shape / dtype                 notes
=================== ============================ ==========================================
``task``            0-d unicode                  e.g. ``"planar-reacher"``
``contexts``        ``[C_all, c]`` float64
``demo_context_ids`` ``[C_demo]`` int64            unique indices into ``contexts``
``trajectories``    ``[C_demo, N, T, dof]`` float64 joint (or task-space) positions
``weights``         ``[C_demo, N, D]`` float64      optional (absent key = ``None``)
``descriptors``     ``[C_demo, N, T, F]`` float64   optional (absent key = ``None``)
``source``          0-d unicode                  provenance
``format_version``  0-d int64                    :data:`FORMAT_VERSION`
=================== ============================ ==========================================

Every problem with a file raises :class:`vigor.errors.UserError` with one line naming the file and the
problem, which the CLI prints without a traceback.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vigor.arrays import read_npz
from vigor.errors import UserError
from vigor.files import write_atomically
from vigor.tasks import TASKS, get_task
from vigor.tasks.base import Task

#: Version of the file layout written by :func:`save_dataset`; :func:`load_dataset` reads only this one.
FORMAT_VERSION = 1

_REQUIRED_KEYS = ("task", "contexts", "demo_context_ids", "trajectories", "source", "format_version")
_OPTIONAL_KEYS = ("weights", "descriptors", "start_position")
_FLOAT_KEYS = ("contexts", "trajectories", "weights", "descriptors", "start_position")
_STRING_KEYS = ("task", "source")


@dataclass
class DemoDataset:
    """Demonstrations of one task.

    Attributes:
        task: task name, e.g. ``"planar-reacher"``.
        contexts: ``[C_all, c]`` all contexts of the task (train/test contexts are drawn from these).
        demo_context_ids: ``[C_demo]`` int64 indices into ``contexts`` of the contexts with demonstrations.
        trajectories: ``[C_demo, N, T, dof]`` joint (or task-space) positions as demonstrated.
        weights: ``[C_demo, N, D]`` ProMP parameters (basis-major, the task's ProMP convention) or ``None``.
        descriptors: ``[C_demo, N, T, F]`` descriptors of ``trajectories``, or ``None`` (recompute them with
            :func:`compute_descriptors`).
        source: provenance text.
        format_version: file layout version (:data:`FORMAT_VERSION`).
        start_position: ``[dof]`` the start of the ProMP rollouts the demonstrations were made with, or
            ``None`` for the task's default (runs on the dataset roll out from it).
        generated: made in this process by a synthetic expert (:func:`vigor.demos.builtin_dataset`), not
            read from a file (not stored: a saved dataset loads as read).
    """

    task: str
    contexts: np.ndarray
    demo_context_ids: np.ndarray
    trajectories: np.ndarray
    weights: np.ndarray | None
    descriptors: np.ndarray | None
    source: str
    format_version: int = FORMAT_VERSION
    start_position: np.ndarray | None = None
    generated: bool = False

    @property
    def demo_contexts(self) -> np.ndarray:
        """``[C_demo, c]``: the contexts that have demonstrations."""
        return self.contexts[self.demo_context_ids]


def compute_descriptors(task: Task, trajectories: np.ndarray, contexts: np.ndarray) -> np.ndarray:
    """Descriptors of demonstrations, batched over contexts and demonstrations.

    Args:
        task: the task (its descriptor variant decides ``F``).
        trajectories: ``[C, N, T, dof]``.
        contexts: ``[C, c]``, the context of each row of ``trajectories``.

    Returns:
        ``[C, N, T, F]`` float64 numpy array.
    """
    num_contexts, num_demos = trajectories.shape[:2]
    flat_contexts = np.repeat(np.asarray(contexts, dtype=np.float64), num_demos, axis=0)  # [C * N, c]
    flat = task.descriptors(
        np.asarray(trajectories, dtype=np.float64).reshape(-1, *trajectories.shape[2:]), flat_contexts
    )
    return flat.detach().cpu().numpy().reshape(num_contexts, num_demos, *flat.shape[1:])


# ---------------------------------------------------------------------------------------------- saving
def save_dataset(dataset: DemoDataset, path: str | Path) -> None:
    """Write ``dataset`` to ``path`` exactly (no ``.npz`` suffix is appended) as a compressed npz archive.

    Only plain numeric arrays and 0-d unicode arrays are written, so the file loads with
    ``allow_pickle=False``. The arrays are checked for structure (dtypes, strings) but not against a task;
    :func:`load_dataset` does that. The file is written to a temporary name and renamed, so a crash never
    leaves a half-written dataset behind.
    """
    path = Path(path)
    where = str(path)
    arrays: dict[str, np.ndarray] = {
        "task": _string_array(dataset.task, "task", where),
        "source": _string_array(dataset.source, "source", where),
        "format_version": np.asarray(int(dataset.format_version), dtype=np.int64),
        "demo_context_ids": _integer_array(dataset.demo_context_ids, "demo_context_ids", where),
    }
    for key in _FLOAT_KEYS:
        value = getattr(dataset, key)
        if value is not None:
            arrays[key] = _float_array(value, key, where)
    buffer = io.BytesIO()
    # A file object, not a name: np.savez would append ".npz" to a name without it. No allow_pickle=False
    # here: numpy < 2.1 would store it as an array; the dtype checks above already rule out object arrays.
    np.savez_compressed(buffer, **arrays)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, buffer.getbuffer())
    except OSError as error:
        raise UserError(f"{where}: cannot write ({error.strerror or error})") from None


# --------------------------------------------------------------------------------------------- loading
def load_dataset(
    path: str | Path, task: Task | None = None, *, check_descriptor_features: bool = True
) -> DemoDataset:
    """Read and validate a dataset file.

    Args:
        path: the ``.npz`` file.
        task: the task the data is for. The file's ``task`` must name it, and every shape (including the
            descriptors' ``F`` of this descriptor variant, unless ``check_descriptor_features`` is off) is
            checked against it. When ``None``, the task named in the file is looked up in
            :data:`vigor.tasks.TASKS` and everything except the descriptors' feature count is checked (the
            file does not say which descriptor variant made them).

    Returns:
        The dataset, with float64 arrays and int64 ``demo_context_ids``.

    Raises:
        UserError: one line naming the file and the problem.
    """
    where = str(path)
    path = Path(path)
    if not path.exists():
        raise UserError(f"{where}: not found")
    if path.is_dir():
        raise UserError(f"{where}: is a directory, not a .npz file")
    raw = read_npz(path, where, keys=_KEYS)

    missing = [key for key in _REQUIRED_KEYS if key not in raw]
    if missing:
        raise UserError(f"{where}: missing key {missing[0]!r}")
    # The version first: a newer layout may differ in any other key.
    version = raw["format_version"]
    if version.ndim != 0 or version.dtype.kind not in "iu":
        raise UserError(f"{where}: format_version must be a single integer, got {_describe(version)}")
    if int(version) != FORMAT_VERSION:
        raise UserError(
            f"{where}: unsupported format_version {int(version)} (this vigor reads version {FORMAT_VERSION})"
        )
    strings = {key: _read_string(raw[key], key, where) for key in _STRING_KEYS}
    dataset = DemoDataset(
        task=strings["task"],
        contexts=_float_array(raw["contexts"], "contexts", where),
        demo_context_ids=_integer_array(raw["demo_context_ids"], "demo_context_ids", where),
        trajectories=_float_array(raw["trajectories"], "trajectories", where),
        weights=_float_array(raw["weights"], "weights", where) if "weights" in raw else None,
        descriptors=_float_array(raw["descriptors"], "descriptors", where) if "descriptors" in raw else None,
        source=strings["source"],
        format_version=int(version),
        start_position=_float_array(raw["start_position"], "start_position", where)
        if "start_position" in raw
        else None,
    )
    if task is None:
        task = _task_named(dataset.task, where)
        validate_dataset(dataset, task, where, check_descriptor_features=False)
    else:
        validate_dataset(dataset, task, where, check_descriptor_features=check_descriptor_features)
    return dataset


_KEYS = frozenset(_REQUIRED_KEYS + _OPTIONAL_KEYS)


def _task_named(name: str, where: str) -> Task:
    if name not in TASKS:
        known = ", ".join(sorted(TASKS))
        raise UserError(f"{where}: dataset is for unknown task {name!r} (known tasks: {known})")
    return get_task(name)


# ------------------------------------------------------------------------------------------ validation
def validate_dataset(
    dataset: DemoDataset, task: Task, path: str, *, check_descriptor_features: bool = True
) -> None:
    """Check a dataset against a task; raise ``UserError("<path>: <problem>")`` on the first problem.

    Checks: the task name; ``contexts`` ``[C_all, task.context_dim]`` with ``C_all >= 1``;
    ``demo_context_ids`` ``[C_demo]`` integers, unique, in ``[0, C_all)``, ``C_demo >= 1``; ``trajectories``
    ``[C_demo, N, task.num_steps, task.promp.num_dof]`` with ``N >= 1``; ``weights``
    ``[C_demo, N, task.promp.num_params]``; ``descriptors`` ``[C_demo, N, T, task.num_features]`` (the last
    entry only when ``check_descriptor_features``); all numeric arrays finite; the contexts within the
    task's ``context_limit``.

    Args:
        dataset: the dataset to check.
        task: the task it must match.
        path: the file name used in error messages.
        check_descriptor_features: compare the descriptors' ``F`` with this task's descriptor variant.
    """
    if dataset.task != task.name:
        raise UserError(f"{path}: dataset is for task {dataset.task!r}, not {task.name!r}")
    for key in _FLOAT_KEYS:
        value = getattr(dataset, key)
        if value is not None and (not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu"):
            raise UserError(f"{path}: {key} must be a numeric array, got {_describe(value)}")
    ids = dataset.demo_context_ids
    if not isinstance(ids, np.ndarray) or ids.dtype.kind not in "iu":
        raise UserError(f"{path}: demo_context_ids must be integers, got {_describe(ids)}")

    shapes = _ShapeChecker(path, task.name)
    shapes.check("contexts", dataset.contexts, ["C_all", task.context_dim])
    shapes.check("demo_context_ids", ids, ["C_demo"])
    shapes.bind("C_demo", len(ids), "len(demo_context_ids)")
    shapes.check("trajectories", dataset.trajectories, ["C_demo", "N", task.num_steps, task.promp.num_dof])
    if dataset.weights is not None:
        shapes.check("weights", dataset.weights, ["C_demo", "N", task.promp.num_params])
    if dataset.descriptors is not None:
        features = task.num_features if check_descriptor_features else "F"
        shapes.check("descriptors", dataset.descriptors, ["C_demo", "N", task.num_steps, features])
    if dataset.start_position is not None:
        shapes.check("start_position", dataset.start_position, [task.promp.num_dof])

    if len(dataset.contexts) == 0:
        raise UserError(f"{path}: contexts is empty")
    if len(ids) == 0:
        raise UserError(f"{path}: demo_context_ids is empty (no demonstrations)")
    if dataset.trajectories.shape[1] == 0:
        raise UserError(f"{path}: trajectories has no demonstrations per context (N = 0)")
    if ids.min() < 0 or ids.max() >= len(dataset.contexts):
        raise UserError(
            f"{path}: demo_context_ids out of range (values {int(ids.min())}..{int(ids.max())}, "
            f"{len(dataset.contexts)} contexts)"
        )
    if len(np.unique(ids)) != len(ids):
        raise UserError(f"{path}: demo_context_ids contains duplicates")
    for key in _FLOAT_KEYS:
        value = getattr(dataset, key)
        if value is not None and not np.isfinite(value).all():
            raise UserError(f"{path}: {key} contains NaN or infinite values")
    try:  # finite but far outside what the task can mean (1e300): refused, never trained on
        task.validate_contexts(dataset.contexts)
    except ValueError as error:
        raise UserError(f"{path}: contexts: {error}") from None


class _ShapeChecker:
    """Matches shapes against patterns of fixed sizes and named sizes (``"N"``) that must agree across
    arrays; the first array to use a name binds it."""

    def __init__(self, path: str, task_name: str) -> None:
        self.path, self.task_name = path, task_name
        self.sizes: dict[str, tuple[int, str]] = {}  # name -> (size, which array bound it)

    def bind(self, name: str, size: int, origin: str) -> None:
        self.sizes[name] = (size, origin)

    def check(self, key: str, array: np.ndarray, pattern: list[int | str]) -> None:
        shape = list(array.shape)
        problem = None
        if len(shape) != len(pattern):
            problem = ""
        else:
            for size, expected in zip(shape, pattern, strict=True):
                if isinstance(expected, int):
                    if size != expected:
                        problem = ""
                        break
                elif expected in self.sizes and self.sizes[expected][0] != size:
                    bound, origin = self.sizes[expected]
                    problem = f" with {expected} = {bound} from {origin}"
                    break
        if problem is not None:
            expected_text = ", ".join(str(entry) for entry in pattern)
            raise UserError(
                f"{self.path}: {key} has shape {shape}, expected [{expected_text}]{problem} "
                f"for {self.task_name}"
            )
        for size, expected in zip(shape, pattern, strict=True):
            if isinstance(expected, str) and expected not in self.sizes:
                self.sizes[expected] = (size, key)


# --------------------------------------------------------------------------------------------- helpers
def _describe(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {list(value.shape)}"
    return type(value).__name__


def _float_array(value: object, key: str, where: str) -> np.ndarray:
    """``value`` as a float64 array; anything but real numbers (objects, strings, complex) is an error."""
    array = np.asarray(value) if not isinstance(value, np.ndarray) else value
    if array.dtype.kind not in "fiu":
        raise UserError(f"{where}: {key} must be a numeric array, got {_describe(array)}")
    return np.asarray(array, dtype=np.float64)


def _integer_array(value: object, key: str, where: str) -> np.ndarray:
    array = np.asarray(value) if not isinstance(value, np.ndarray) else value
    if array.dtype.kind not in "iu":
        raise UserError(f"{where}: {key} must be integers, got {_describe(array)}")
    return np.asarray(array, dtype=np.int64)


def _string_array(value: object, key: str, where: str) -> np.ndarray:
    if not isinstance(value, str):
        raise UserError(f"{where}: {key} must be a string, got {type(value).__name__}")
    return np.asarray(value, dtype=np.str_)


def _read_string(array: np.ndarray, key: str, where: str) -> str:
    if array.ndim != 0 or array.dtype.kind != "U":
        raise UserError(f"{where}: {key} must be a single string, got {_describe(array)}")
    return str(array[()])
