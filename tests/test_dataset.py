"""The demonstration dataset file (save/load/validate) and the import of the original VIGOR data."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vigor.demos.builtin as builtin
from vigor.demos import load_demos
from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import (
    FORMAT_VERSION,
    DemoDataset,
    compute_descriptors,
    load_dataset,
    save_dataset,
    validate_dataset,
)
from vigor.demos.original import import_original
from vigor.demos.split import balanced, expert_descriptors, split_data
from vigor.errors import UserError
from vigor.runner import prepare, resolve_config
from vigor.tasks import TASKS
from vigor.tasks.base import ExpertFailure
from vigor.tasks.box_pusher import packaged_dataset_path
from vigor.tasks.planar_reacher import PlanarReacher

# The shared folder sits beside the repository (../shared); the data must never be copied into the project.
HUMAN_DEMOS = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "vigor-human-demos"
HUMAN_DEMOS = HUMAN_DEMOS / "planar_reacher"
needs_human_demos = pytest.mark.skipif(
    not HUMAN_DEMOS.is_dir(), reason=f"human planar demonstrations not found at {HUMAN_DEMOS}"
)


@pytest.fixture(scope="module")
def task() -> PlanarReacher:
    return PlanarReacher()


def small_dataset(
    task: PlanarReacher, num_contexts: int = 7, num_demo: int = 3, num_demos: int = 2
) -> DemoDataset:
    """A valid planar dataset: ``num_demo`` of ``num_contexts`` contexts with ``num_demos`` demos each."""
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(num_contexts, rng)
    ids = np.array([4, 0, 2][:num_demo], dtype=np.int64)
    weights = rng.normal(size=(num_demo, num_demos, task.promp.num_params))
    trajectories = task.promp.rollout(weights)
    return DemoDataset(
        task=task.name,
        contexts=contexts,
        demo_context_ids=ids,
        trajectories=trajectories,
        weights=weights,
        descriptors=compute_descriptors(task, trajectories, contexts[ids]),
        source="unit test",
    )


def raw_arrays(dataset: DemoDataset) -> dict[str, np.ndarray]:
    """The arrays :func:`save_dataset` writes, for tests that write broken files by hand."""
    arrays = {
        "task": np.array(dataset.task),
        "contexts": dataset.contexts,
        "demo_context_ids": dataset.demo_context_ids,
        "trajectories": dataset.trajectories,
        "weights": dataset.weights,
        "descriptors": dataset.descriptors,
        "source": np.array(dataset.source),
        "format_version": np.array(FORMAT_VERSION),
    }
    return {key: value for key, value in arrays.items() if value is not None}


def assert_one_line_error(error: pytest.ExceptionInfo[UserError], path: Path | str, *fragments: str) -> None:
    message = str(error.value)
    assert message.startswith(f"{path}: "), message
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message


# -------------------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("optional", [True, False], ids=["with-weights-descriptors", "trajectories-only"])
def test_round_trip(task: PlanarReacher, tmp_path: Path, optional: bool) -> None:
    dataset = small_dataset(task)
    if not optional:
        dataset = replace(dataset, weights=None, descriptors=None)
    path = tmp_path / "demos.npz"
    save_dataset(dataset, path)
    loaded = load_dataset(path, task)
    for key in ("contexts", "demo_context_ids", "trajectories", "weights", "descriptors"):
        expected, actual = getattr(dataset, key), getattr(loaded, key)
        if expected is None:
            assert actual is None
        else:
            np.testing.assert_array_equal(actual, expected)
            assert actual.dtype == (np.int64 if key == "demo_context_ids" else np.float64)
    assert (loaded.task, loaded.source, loaded.format_version) == (task.name, "unit test", FORMAT_VERSION)
    np.testing.assert_array_equal(loaded.demo_contexts, dataset.contexts[[4, 0, 2]])
    # No pickles: the file is plain arrays that load without allow_pickle, strings as 0-d unicode arrays.
    with np.load(path, allow_pickle=False) as archive:
        assert archive["task"].dtype.kind == "U" and archive["task"].ndim == 0
        assert all(archive[key].dtype != object for key in archive.files)
    assert load_dataset(path).task == task.name  # the task looked up by name


def test_save_writes_exactly_the_given_path(task: PlanarReacher, tmp_path: Path) -> None:
    path = tmp_path / "sub" / "demos.data"  # np.savez alone would write demos.data.npz
    save_dataset(small_dataset(task), path)
    assert path.is_file() and sorted(p.name for p in path.parent.iterdir()) == ["demos.data"]
    assert load_dataset(path, task).trajectories.shape == (3, 2, 30, 5)


def test_descriptors_of_another_variant_load_without_a_task(task: PlanarReacher, tmp_path: Path) -> None:
    linkwise = PlanarReacher(descriptor="linkwise")
    dataset = small_dataset(task)
    dataset.descriptors = compute_descriptors(linkwise, dataset.trajectories, dataset.demo_contexts)
    path = tmp_path / "linkwise.npz"
    save_dataset(dataset, path)
    assert load_dataset(path).descriptors.shape[-1] == 20  # variant unknown: F is not checked
    assert load_dataset(path, linkwise).descriptors.shape[-1] == 20
    with pytest.raises(UserError) as error:
        load_dataset(path, task)
    assert_one_line_error(error, path, "descriptors has shape [3, 2, 30, 20], expected [C_demo, N, 30, 4]")


def test_a_run_of_another_variant_uses_a_file_with_geometric_descriptors(tmp_path: Path) -> None:
    """The descriptor ablations on imported data: the file's descriptors are geometric (as the original
    data's), the run's variant computes its own from the trajectories."""
    geometric = PlanarReacher()
    dataset = builtin_dataset(geometric)
    dataset = replace(
        dataset, descriptors=compute_descriptors(geometric, dataset.trajectories, dataset.demo_contexts)
    )
    path = tmp_path / "geometric.npz"
    save_dataset(dataset, path)
    angles = PlanarReacher(descriptor="angles")
    assert load_demos(str(path), angles).descriptors is None  # another variant's: left out
    assert load_demos(str(path), geometric).descriptors.shape[-1] == geometric.num_features
    config = resolve_config("planar-reacher", overrides=[f"data.demos={path}", "descriptor=angles"])
    task, data = prepare(config)
    assert expert_descriptors(task, data).shape[-1] == angles.num_features != geometric.num_features


def test_raw_demonstrations_from_a_file_of_promp_fits_is_an_error(tmp_path: Path) -> None:
    """A file of ProMP fits stores the rollouts of its weights as its trajectories (the original data
    imported with ``--source promp``): the Raw ablation on it would silently be the default setting."""
    task = PlanarReacher()
    dataset = builtin_dataset(task)
    raw = resolve_config("planar-reacher", overrides=["data.demonstrations=raw"])
    _, data = prepare(raw)  # the built-in demonstrations are not ProMP rollouts
    rollouts = task.promp.rollout(data.expert_weights)
    assert np.abs(rollouts - data.expert_trajectories).max() > 0.1
    fits = replace(dataset, trajectories=task.promp.rollout(dataset.weights), descriptors=None)
    path = tmp_path / "fits.npz"
    save_dataset(fits, path)
    prepare(resolve_config("planar-reacher", overrides=[f"data.demos={path}"]))  # the ProMP setting runs
    with pytest.raises(UserError) as error:
        prepare(resolve_config("planar-reacher", overrides=[f"data.demos={path}", "data.demonstrations=raw"]))
    assert_one_line_error(error, path, "its trajectories are the ProMP rollouts of its weights")


# ------------------------------------------------------------------------------------------- bad files
def write_raw(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as file:
        np.savez(file, **arrays)


def _truncated(path: Path, dataset: DemoDataset) -> None:
    save_dataset(dataset, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _corrupt_member(path: Path, dataset: DemoDataset) -> None:
    # The zip directory at the end survives; a compressed member in the middle does not.
    save_dataset(dataset, path)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    path.write_bytes(bytes(data))


def _plain_npy(path: Path, dataset: DemoDataset) -> None:
    with open(path, "wb") as file:
        np.save(file, dataset.trajectories)


def _modified(**changes: object) -> Callable[[Path, DemoDataset], None]:
    def write(path: Path, dataset: DemoDataset) -> None:
        arrays = raw_arrays(dataset)
        for key, value in changes.items():
            if value is None:
                del arrays[key]
            elif callable(value):
                arrays[key] = value(arrays[key])
            else:
                arrays[key] = value
        write_raw(path, arrays)

    return write


def _with_nan(array: np.ndarray) -> np.ndarray:
    array = array.copy()
    array.flat[7] = np.nan
    return array


BAD_FILES: dict[str, tuple[Callable[[Path, DemoDataset], None], str]] = {
    "zero-bytes": (lambda path, _: path.write_bytes(b""), "not a valid .npz file"),
    "text-file": (lambda path, _: path.write_text("task,contexts\nplanar,1\n"), "not a valid .npz file"),
    "truncated": (_truncated, "not a valid .npz file (truncated or wrong format)"),
    "corrupt-member": (_corrupt_member, "not a valid .npz file"),
    "plain-npy": (_plain_npy, "not a valid .npz file"),
    "pickled-objects": (
        _modified(source=np.array([{"a": 1}], dtype=object)),
        "source holds pickled Python objects",
    ),
    "missing-key": (_modified(trajectories=None), "missing key 'trajectories'"),
    "unknown-key": (_modified(extra=np.zeros(3)), "unknown key 'extra'"),
    "other-task": (
        _modified(task=np.array("panda-reacher")),
        "dataset is for task 'panda-reacher', not 'planar-reacher'",
    ),
    "wrong-dof": (
        _modified(trajectories=lambda a: a[..., :4]),
        "trajectories has shape [3, 2, 30, 4], expected [C_demo, N, 30, 5] for planar-reacher",
    ),
    "wrong-steps": (_modified(trajectories=lambda a: a[:, :, :20]), "trajectories has shape [3, 2, 20, 5]"),
    "wrong-ndim": (_modified(trajectories=lambda a: a[0]), "trajectories has shape [2, 30, 5]"),
    "wrong-context-dim": (
        _modified(contexts=lambda a: a[:, :3]),
        "contexts has shape [7, 3], expected [C_all, 4]",
    ),
    "wrong-num-params": (
        _modified(weights=lambda a: a[..., :24]),
        "weights has shape [3, 2, 24], expected [C_demo, N, 25]",
    ),
    "demo-count-mismatch": (
        _modified(weights=lambda a: a[:, :1]),
        "weights has shape [3, 1, 25], expected [C_demo, N, 25] with N = 2",
    ),
    "context-count-mismatch": (
        _modified(trajectories=lambda a: a[:2]),
        "trajectories has shape [2, 2, 30, 5], expected [C_demo, N, 30, 5] "
        "with C_demo = 3 from len(demo_context_ids)",
    ),
    "wrong-features": (_modified(descriptors=lambda a: a[..., :3]), "descriptors has shape [3, 2, 30, 3]"),
    "nan-weights": (_modified(weights=_with_nan), "weights contains NaN or infinite values"),
    "inf-trajectories": (
        _modified(trajectories=lambda a: a * np.inf),
        "trajectories contains NaN or infinite values",
    ),
    "nan-contexts": (_modified(contexts=_with_nan), "contexts contains NaN or infinite values"),
    "nan-descriptors": (_modified(descriptors=_with_nan), "descriptors contains NaN or infinite values"),
    "huge-context": (
        _modified(contexts=lambda a: np.where(np.arange(a.size).reshape(a.shape) == 1, 1e300, a)),
        "contexts: context 0 coordinate 1 = 1e+300 lies outside planar-reacher's bound +-10",
    ),
    "ids-out-of-range": (_modified(demo_context_ids=np.array([4, 0, 7])), "demo_context_ids out of range"),
    "ids-negative": (_modified(demo_context_ids=np.array([4, -1, 2])), "demo_context_ids out of range"),
    "ids-duplicate": (
        _modified(demo_context_ids=np.array([4, 0, 4])),
        "demo_context_ids contains duplicates",
    ),
    "ids-float": (_modified(demo_context_ids=np.array([4.0, 0.0, 2.0])), "demo_context_ids must be integers"),
    "string-contexts": (_modified(contexts=np.array([["a"] * 4] * 7)), "contexts must be a numeric array"),
    "task-not-a-string": (_modified(task=np.array(3)), "task must be a single string"),
    "future-version": (_modified(format_version=np.array(2)), "unsupported format_version 2"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_file_gives_one_line_user_error(task: PlanarReacher, tmp_path: Path, case: str) -> None:
    write, fragment = BAD_FILES[case]
    path = tmp_path / "demos.npz"
    write(path, small_dataset(task))
    with pytest.raises(UserError) as error:
        load_dataset(path, task)
    assert_one_line_error(error, path, fragment)


def test_missing_file_and_directory(task: PlanarReacher, tmp_path: Path) -> None:
    with pytest.raises(UserError) as error:
        load_dataset(tmp_path / "demos.npz", task)
    assert_one_line_error(error, tmp_path / "demos.npz", "not found")
    with pytest.raises(UserError) as error:
        load_dataset(tmp_path)
    assert_one_line_error(error, tmp_path, "is a directory")


def test_unknown_task_without_a_task_object(task: PlanarReacher, tmp_path: Path) -> None:
    path = tmp_path / "demos.npz"
    _modified(task=np.array("table-tennis"))(path, small_dataset(task))
    with pytest.raises(UserError) as error:
        load_dataset(path)
    assert_one_line_error(error, path, "unknown task 'table-tennis'", "planar-reacher")


def test_validate_in_memory(task: PlanarReacher) -> None:
    dataset = small_dataset(task)
    validate_dataset(dataset, task, "memory")
    with pytest.raises(UserError, match=r"^memory: demo_context_ids is empty"):
        validate_dataset(
            replace(
                dataset,
                demo_context_ids=dataset.demo_context_ids[:0],
                trajectories=dataset.trajectories[:0],
                weights=None,
                descriptors=None,
            ),
            task,
            "memory",
        )
    with pytest.raises(UserError, match=r"^memory: trajectories has no demonstrations"):
        validate_dataset(
            replace(dataset, trajectories=dataset.trajectories[:, :0], weights=None, descriptors=None),
            task,
            "memory",
        )


# --------------------------------------------------------------------------- import of the human data
def _stored(relative: str) -> np.ndarray:
    return np.load(HUMAN_DEMOS / relative, allow_pickle=False)["arr_0"]


@needs_human_demos
@pytest.mark.parametrize(
    ("variant", "promp_file", "raw_file"),
    [
        ("geometric", "geometric", "reward_likes"),
        ("linkwise", "linkwise", "linkwise"),
        ("angles", "angles", "angles"),
    ],
)
def test_import_human_promp_and_raw(variant: str, promp_file: str, raw_file: str) -> None:
    task = PlanarReacher(descriptor=variant)
    promp = import_original(HUMAN_DEMOS, task)
    contexts = np.load(HUMAN_DEMOS / "promp_fits" / "contexts.npy")
    np.testing.assert_array_equal(promp.contexts, contexts)
    np.testing.assert_array_equal(promp.demo_context_ids, np.arange(12))
    np.testing.assert_array_equal(promp.weights, _stored("promp_fits/promp_weights.npz"))
    assert "promp_fits" in promp.source
    # Measured: 4.4e-16 (rollout), 4.0e-15 (descriptors).
    stored_angles = _stored("promp_fits/angles.npz")[..., :5]
    np.testing.assert_allclose(promp.trajectories, stored_angles, rtol=0, atol=1e-12)
    np.testing.assert_allclose(promp.descriptors, _stored(f"promp_fits/{promp_file}.npz"), rtol=0, atol=1e-12)

    raw = import_original(HUMAN_DEMOS, task, source="raw")
    np.testing.assert_array_equal(raw.trajectories, _stored("raw_demonstrations/samples.npz"))
    np.testing.assert_array_equal(raw.contexts, contexts)
    assert "raw_demonstrations" in raw.source
    # Measured: 1.8e-15.
    stored_descriptors = _stored(f"raw_demonstrations/{raw_file}.npz")
    np.testing.assert_allclose(raw.descriptors, stored_descriptors, rtol=0, atol=1e-12)


@needs_human_demos
def test_raw_ridge_fit_rolls_out_close_to_the_raw_demos(task: PlanarReacher) -> None:
    raw = import_original(HUMAN_DEMOS, task, source="raw")
    rollout = task.promp.rollout(raw.weights)
    error = np.abs(rollout - raw.trajectories)
    rms_per_demo = np.sqrt((error**2).mean(axis=(2, 3)))
    # Measured on the shipped data: per-demo RMS 0.16 rad median, 0.24 max; largest single error 1.34 rad, at
    # steps 3-6, where the ProMP is still pinned to the start by its two zero bases and fast human starts
    # cannot be followed. A 5-basis ProMP is a coarse summary of a raw demonstration.
    assert rms_per_demo.max() < 0.3
    assert np.median(rms_per_demo) < 0.2
    assert error.max() < 1.5
    # And it is the ridge (1e-6) least-squares fit: the normal equations Phi^T (Y - Phi W) = 1e-6 W hold.
    basis_weights = raw.weights.reshape(12, 10, 5, 5) * task.promp.weight_scale  # [C, N, basis, joint]
    residual_projection = task.promp.basis.T @ (raw.trajectories - rollout)
    np.testing.assert_allclose(residual_projection, 1e-6 * basis_weights, rtol=0, atol=1e-12)


@needs_human_demos
def test_imported_human_data_round_trips(task: PlanarReacher, tmp_path: Path) -> None:
    dataset = import_original(HUMAN_DEMOS, task)
    save_dataset(dataset, tmp_path / "human.npz")
    loaded = load_dataset(tmp_path / "human.npz", task)
    np.testing.assert_array_equal(loaded.descriptors, dataset.descriptors)
    assert loaded.source == dataset.source


# --------------------------------------------------------------------- import of a synthetic layout
def write_original_layout(root: Path, task: PlanarReacher) -> Path:
    """A small planar folder in the original layout (5 of 9 contexts with 3 demos), made from the task."""
    rng = np.random.default_rng(1)
    contexts = task.sample_contexts(9, rng)
    weights = rng.normal(size=(5, 3, 25))
    angles = task.promp.rollout(weights)
    context_features = np.broadcast_to(contexts[:5, None, None, :], (5, 3, 30, 4))
    for name, trajectories in (("promp_fits", angles), ("raw_demonstrations", angles + 0.01)):
        folder = root / name
        folder.mkdir(parents=True)
        np.save(folder / "contexts.npy", contexts)
        np.savez(folder / "angles.npz", np.concatenate((trajectories, context_features), axis=-1))
    np.savez(root / "promp_fits" / "promp_weights.npz", weights)
    np.savez(root / "raw_demonstrations" / "samples.npz", angles + 0.01)
    return root


def test_import_synthetic_layout(task: PlanarReacher, tmp_path: Path) -> None:
    root = write_original_layout(tmp_path / "planar_reacher", task)
    promp = import_original(root, task)
    assert promp.trajectories.shape == (5, 3, 30, 5) and promp.contexts.shape == (9, 4)
    np.testing.assert_array_equal(promp.demo_context_ids, np.arange(5))
    raw = import_original(root, task, source="raw")
    np.testing.assert_allclose(raw.trajectories, promp.trajectories + 0.01, rtol=0, atol=1e-15)
    assert raw.weights.shape == (5, 3, 25)


def _replace_file(relative: str, write: Callable[[Path], None]) -> Callable[[Path], str]:
    def apply(root: Path) -> str:
        (root / relative).unlink(missing_ok=True)
        write(root / relative)
        return str(root / relative)

    return apply


def _delete(relative: str) -> Callable[[Path], str]:
    def apply(root: Path) -> str:
        (root / relative).unlink()
        return str(root / relative)

    return apply


BAD_LAYOUTS: dict[str, tuple[str, Callable[[Path], str], str]] = {
    "missing-weights": ("promp", _delete("promp_fits/promp_weights.npz"), "not found"),
    "missing-angles": ("promp", _delete("promp_fits/angles.npz"), "not found"),
    "missing-contexts": ("promp", _delete("promp_fits/contexts.npy"), "not found"),
    "missing-samples": ("raw", _delete("raw_demonstrations/samples.npz"), "not found"),
    "weights-wrong-shape": (
        "promp",
        _replace_file("promp_fits/promp_weights.npz", lambda p: np.savez(p, np.zeros((5, 3, 24)))),
        "has shape [5, 3, 24], expected [C_demo, N, 25]",
    ),
    "weights-nan": (
        "promp",
        _replace_file("promp_fits/promp_weights.npz", lambda p: np.savez(p, np.full((5, 3, 25), np.nan))),
        "contains NaN or infinite values",
    ),
    "weights-wrong-key": (
        "promp",
        _replace_file("promp_fits/promp_weights.npz", lambda p: np.savez(p, weights=np.zeros((5, 3, 25)))),
        "missing key 'arr_0'",
    ),
    "weights-text": (
        "promp",
        _replace_file("promp_fits/promp_weights.npz", lambda p: p.write_text("not numpy")),
        "not a valid .npz file",
    ),
    "contexts-text": (
        "promp",
        _replace_file("promp_fits/contexts.npy", lambda p: p.write_text("1,2,3,4")),
        "not a valid .npy file",
    ),
    "contexts-pickled": (
        "promp",
        _replace_file("promp_fits/contexts.npy", lambda p: np.save(p, np.array([{}], dtype=object))),
        "pickled Python objects",
    ),
    "contexts-too-few": (
        "promp",
        _replace_file("promp_fits/contexts.npy", lambda p: np.save(p, np.zeros((3, 4)))),
        "has 3 contexts, fewer than the 5 with demonstrations",
    ),
    "contexts-wrong-dim": (
        "raw",
        _replace_file("raw_demonstrations/contexts.npy", lambda p: np.save(p, np.zeros((9, 2, 2)))),
        "has shape [9, 2, 2], expected [C_all, 4]",
    ),
    "samples-overflowing": (  # finite, but their ProMP fit overflows
        "raw",
        _replace_file(
            "raw_demonstrations/samples.npz", lambda p: np.savez(p, np.full((5, 3, 30, 5), -1e308))
        ),
        "angles too large for a ProMP fit",
    ),
    "angles-from-another-basis": (
        "promp",
        _replace_file("promp_fits/angles.npz", lambda p: np.savez(p, np.zeros((5, 3, 30, 9)))),
        "rollout of these weights differs from angles.npz",
    ),
    "samples-wrong-steps": (
        "raw",
        _replace_file("raw_demonstrations/samples.npz", lambda p: np.savez(p, np.zeros((5, 3, 50, 5)))),
        "has shape [5, 3, 50, 5], expected [C_demo, N, 30, 5]",
    ),
}


@pytest.mark.parametrize("case", list(BAD_LAYOUTS))
def test_import_bad_layout_gives_one_line_user_error(task: PlanarReacher, tmp_path: Path, case: str) -> None:
    source, damage, fragment = BAD_LAYOUTS[case]
    root = write_original_layout(tmp_path / "planar_reacher", task)
    damaged = damage(root)
    with pytest.raises(UserError) as error, warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the one line is all the user sees
        import_original(root, task, source=source)
    # The weights-vs-angles check names the weights file; every other problem names the damaged file.
    named = str(root / "promp_fits" / "promp_weights.npz") if case == "angles-from-another-basis" else damaged
    assert_one_line_error(error, named, fragment)


def test_import_wrong_contexts_in_angles(task: PlanarReacher, tmp_path: Path) -> None:
    root = write_original_layout(tmp_path / "planar_reacher", task)
    np.save(root / "promp_fits" / "contexts.npy", np.zeros((9, 4)))
    with pytest.raises(UserError) as error:
        import_original(root, task)
    assert_one_line_error(error, root / "promp_fits" / "angles.npz", "context features differ")


def test_import_errors_about_folder_task_and_source(task: PlanarReacher, tmp_path: Path) -> None:
    with pytest.raises(UserError) as error:
        import_original(tmp_path / "absent", task)
    assert_one_line_error(error, tmp_path / "absent", "not found")
    (tmp_path / "file").write_text("")
    with pytest.raises(UserError) as error:
        import_original(tmp_path / "file", task)
    assert_one_line_error(error, tmp_path / "file", "not a directory")
    with pytest.raises(UserError) as error:
        import_original(tmp_path, task, source="em")
    assert_one_line_error(error, tmp_path, "unknown source 'em'")

    class OtherTask(PlanarReacher):
        name = "other-task"

    assert "other-task" not in TASKS
    with pytest.raises(UserError) as error:
        import_original(tmp_path, OtherTask())
    assert_one_line_error(error, tmp_path, "no importer for task 'other-task'")


@settings(max_examples=200, deadline=None)
@given(
    available=st.lists(st.integers(1, 6), min_size=1, max_size=6),
    fraction=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_a_balanced_draw_is_as_even_as_the_strata_allow(available, fraction, seed) -> None:
    strata = np.repeat(np.arange(len(available)), available)
    rng = np.random.default_rng(seed)
    k = int(round(fraction * len(strata)))
    chosen = rng.choice(len(strata), k, replace=False)
    result = balanced(chosen, strata, rng)
    assert len(result) == k and len(set(result.tolist())) == k
    counts = np.bincount(strata[result], minlength=len(available))
    # as even as possible: no stratum with candidates left has two fewer than another
    short = counts < np.array(available)
    assert not short.any() or counts.max() - counts[short].min() <= 1
    was = np.bincount(strata[chosen], minlength=len(available))
    was_short = was < np.array(available)
    if not was_short.any() or was.max() - was[was_short].min() <= 1:
        np.testing.assert_array_equal(result, chosen)  # a balanced draw is kept, order included


def test_box_pusher_train_contexts_are_balanced_over_its_strata() -> None:
    """C.3: the training contexts are balanced over the correlation of sideways shift and rotation. With
    the packaged file and the paper's 24 train contexts every (residual third, side) stratum gets 4; the
    built-in data's 6 contexts are one per stratum, so its splits are the draws they always were."""
    task = TASKS["box-pusher"].make()
    full = load_dataset(packaged_dataset_path(), task)
    assert np.array_equal(task.context_strata(full.contexts[:12]), np.tile(np.arange(6), 2))
    for seed in range(5):
        config = resolve_config(
            "box-pusher", "vigor", seed=seed, overrides=["data.num_train_contexts=24"],
            data={"demos": str(packaged_dataset_path())},
        )  # fmt: skip
        data = split_data(config, task, full, "packaged")
        assert np.bincount(task.context_strata(data.train_contexts), minlength=6).tolist() == [4] * 6
        builtin = split_data(
            resolve_config("box-pusher", "vigor", seed=seed), task, load_demos("builtin", task), "b"
        )
        rng = np.random.default_rng(seed)
        [rng.permutation(3) for _ in range(6)]
        np.testing.assert_array_equal(builtin.train_ids, rng.choice(6, 6, replace=False))


def test_the_split_digest_covers_a_files_values_and_not_the_last_bits_of_generated_ones() -> None:
    """The digest a checkpoint records covers what its policies were trained on: the split and a file's own
    values (ProMP weights included: bc-t and D-REX fit them even when the discriminators see raw
    trajectories), but not the floats of data generated in this process, whose last bits may differ
    between CPUs."""
    task = PlanarReacher()
    generated = builtin_dataset(task, num_contexts=20, num_demo_contexts=6, demos_per_context=5, seed=7)
    assert generated.generated
    config = resolve_config("planar-reacher", "vigor", data={"demos": "mine.npz"})

    def digest(dataset, seed: int = 0) -> str:
        return split_data(replace(config, seed=seed), task, dataset, "mine.npz").digest

    def nudged(array: np.ndarray) -> np.ndarray:
        return np.nextafter(array, np.inf)

    reference = digest(generated)
    assert digest(replace(generated, trajectories=nudged(generated.trajectories))) == reference
    assert digest(generated, seed=1) != reference
    read = replace(generated, generated=False)  # as loaded from a file
    changes = {
        "trajectories": nudged(read.trajectories),
        "weights": nudged(read.weights),
        "contexts": nudged(read.contexts),
        "start_position": np.zeros(task.promp.num_dof),
    }
    digests = {digest(read)} | {digest(replace(read, **{key: value})) for key, value in changes.items()}
    assert len(digests) == 1 + len(changes) and reference not in digests


@pytest.mark.parametrize(
    "error", [ExpertFailure("context 3 has too few successful strategies"), RuntimeError("a kernel failed")]
)
def test_an_expert_that_cannot_solve_is_one_line_and_any_other_error_a_traceback(monkeypatch, error) -> None:
    spec = builtin.task_spec("planar-reacher")

    def failing_expert(*args: object) -> None:
        raise error

    monkeypatch.setattr(builtin, "task_spec", lambda name: replace(spec, expert=failing_expert))
    task = PlanarReacher()
    if isinstance(error, ExpertFailure):
        with pytest.raises(UserError, match="the planar-reacher synthetic expert: context 3 has too few"):
            builtin_dataset(task, num_contexts=20, num_demo_contexts=6, demos_per_context=5, seed=11)
    else:
        with pytest.raises(RuntimeError, match="a kernel failed"):
            builtin_dataset(task, num_contexts=20, num_demo_contexts=6, demos_per_context=5, seed=11)


@pytest.mark.parametrize("task", ["planar-reacher", "box-pusher"])
def test_the_test_contexts_are_disjoint_from_the_train_contexts(task: str) -> None:
    """The paper draws train and test contexts from one set, disjoint for any seed (Appendix C)."""
    for seed in range(20):
        _, data = prepare(resolve_config(task, "vigor", seed=seed))
        assert not set(data.train_ids.tolist()) & set(data.test_ids.tolist()), seed
        assert len(set(data.test_ids.tolist())) == len(data.test_ids)


def test_expert_descriptors_pair_each_demonstration_with_its_own_context() -> None:
    config = resolve_config("planar-reacher", "vigor", seed=2)
    task, data = prepare(config)
    descriptors = expert_descriptors(task, data)
    Ct, n = data.expert_trajectories.shape[:2]
    for c in range(Ct):
        context = np.repeat(data.train_contexts[c : c + 1], n, axis=0)
        alone = task.descriptors(data.expert_trajectories[c], context)
        block = np.asarray(descriptors[c * n : (c + 1) * n])
        np.testing.assert_allclose(block, np.asarray(alone), atol=1e-12)
