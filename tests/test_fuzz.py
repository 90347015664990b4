"""Property-based fuzzing of every input the command line reads. The targets (each counts its cases under
its own name; the counts are printed at the end of the test session):

* ``dataset loader``: byte mutations of a dataset file;
* ``original importer``: every file of the original repository's layouts (planar ``promp_fits/`` and
  ``raw_demonstrations/``, Panda ``promp_fits/``), built valid from the built-in data, one file at a time
  replaced by a generated array, random or mutated bytes, a folder, or deleted;
* ``--set``: values around each config field's declared range; ``--config``: generated config files;
* ``checkpoints and run directories``: each file of a run directory (checkpoint, config, metrics,
  timings, summary, lock) mutated, read by the reader that reads it (``vigor evaluate``, ``vigor plot``);
* ``sweep specs``: generated spec files and mutations of a valid one (load_spec, resolved and not);
* ``sweep directories``: one file of a sweep's output (a run's summary or config, a metrics table, a
  failure record, the recorded spec) damaged, read by ``vigor sweep status`` and ``vigor reproduce``;
* ``env <task>`` and ``vector env``: generated actions and reset contexts for the gymnasium environments and
  the batched vector environment.

The contract for every generated input: a result, or exactly one ``UserError`` whose message is one line
(what the CLI prints as ``error: ...`` with exit status 2); never another exception, never a hang (no
input may take longer than :data:`DEADLINE`), never more memory than :data:`MEMORY_BOUND_MB` (checked after
each target). The environments follow gymnasium's convention instead: finite observations and rewards, or
one ``ValueError`` of one line. A damaged ``summary.json`` is never a done run. What the fuzzing found is
kept as plain parametrized regression tests beside its target (and in ``tests/test_envs.py``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import resource
import shutil
import tempfile
import warnings
from copy import deepcopy
from datetime import timedelta
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import vigor.envs
from vigor.config import settings_table
from vigor.demos import builtin_dataset
from vigor.demos.dataset import DemoDataset, load_dataset, save_dataset
from vigor.demos.original import import_original
from vigor.envs import VigorVecEnv
from vigor.errors import UserError
from vigor.experiments import figures, records
from vigor.experiments import sweep as sweeps
from vigor.experiments.spec import load_spec
from vigor.plots import plot_learning_curves
from vigor.runner import evaluate_run, read_run_config, resolve_config, train
from vigor.runs import RunDirectory
from vigor.tasks import get_task

#: generated inputs per target (VIGOR_FUZZ_CASES=2000 for a longer hunt); in CI the cases are the same
#: every run (derandomized), so a red run can be reproduced, elsewhere they are new each time
CASES = int(os.environ.get("VIGOR_FUZZ_CASES", "300"))
#: the fuzzing process never grows beyond this (a refused huge shape allocates nothing)
MEMORY_BOUND_MB = 4096
#: no generated input may take longer than this (a hang fails the test)
DEADLINE = timedelta(seconds=20)
FUZZ = settings(
    max_examples=CASES, deadline=DEADLINE, suppress_health_check=list(HealthCheck), database=None,
    derandomize=os.environ.get("CI") == "true",
)  # fmt: skip
SMALL = [
    "policy.samples_per_component=400", "evaluation.samples_per_component=5", "data.num_train_contexts=2",
    "data.num_test_contexts=2", "policy.num_components=2", "discriminator.num_discriminators=2",
    "discriminator.max_epochs=3",
]  # fmt: skip


def _peak_rss_mb() -> float:
    """The process's peak resident memory so far (``ru_maxrss`` is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@pytest.fixture(autouse=True)
def memory_bounded(request):
    """After each target's cases: the process's peak memory is below :data:`MEMORY_BOUND_MB`, so the target
    that grew it is the one named (the peak never falls: a later target fails too, its message says the
    peak was reached before it started)."""
    before = _peak_rss_mb()
    yield
    peak = _peak_rss_mb()
    assert math.isfinite(peak) and peak < MEMORY_BOUND_MB, (
        f"{request.node.name}: peak RSS {peak:.0f} MB, above the bound of {MEMORY_BOUND_MB} MB "
        f"({before:.0f} MB before this target)"
    )


def expect_result_or_one_line(call, counter: dict, name: str):
    """Run ``call``: a result, or one ``UserError`` of one line."""
    counter[name] = counter.get(name, 0) + 1
    try:
        with warnings.catch_warnings():  # a warning before the one line would be noise on the user's screen
            warnings.simplefilter("error", RuntimeWarning)
            return call()
    except UserError as error:
        message = str(error)
        assert message and "\n" not in message, message
        assert len(message) < 2000, message[:200]
        return None


@pytest.fixture(scope="module")
def workspace():
    root = Path(tempfile.mkdtemp(prefix="vigor-fuzz-"))
    task = get_task("planar-reacher")
    full = builtin_dataset(task)
    dataset = DemoDataset(
        task=full.task, contexts=full.contexts[:8], demo_context_ids=np.arange(3),
        trajectories=full.trajectories[:3, :4], weights=full.weights[:3, :4], descriptors=None,
        source="fuzz",
    )  # fmt: skip
    save_dataset(dataset, root / "valid.npz")
    run = root / "run"
    train(resolve_config("planar-reacher", "vigor", overrides=SMALL, iterations=1), run)
    yield {"root": root, "dataset": dataset, "run": run}
    shutil.rmtree(root, ignore_errors=True)


def _mutate(data: bytes, cuts: list[int], flips: list[tuple[int, int]]) -> bytes:
    if not data:  # an empty file (a lock) has no byte to flip
        return data
    mutable = bytearray(data)
    for position, value in flips:
        mutable[position % len(mutable)] ^= value or 1
    for cut in cuts:
        mutable = mutable[: cut % (len(mutable) + 1)]
    return bytes(mutable)


MUTATIONS = st.tuples(
    st.lists(st.integers(0, 10**7), max_size=1),
    st.lists(st.tuples(st.integers(0, 10**7), st.integers(0, 255)), max_size=8),
)


def test_dataset_loader(workspace, fuzz_counts):
    valid = (workspace["root"] / "valid.npz").read_bytes()

    @FUZZ
    @given(MUTATIONS, st.booleans())
    def check(mutation, with_task):
        path = workspace["root"] / "mutated.npz"
        path.write_bytes(_mutate(valid, *mutation))
        task = get_task("planar-reacher") if with_task else None
        expect_result_or_one_line(lambda: load_dataset(path, task), fuzz_counts, "dataset loader")

    check()


ARRAYS = st.one_of(
    st.builds(
        lambda shape, fill: np.full(shape, fill),
        st.lists(st.integers(0, 6), max_size=4).map(tuple),
        st.floats(allow_nan=True, allow_infinity=True),
    ),  # fmt: skip
    st.builds(lambda n: np.arange(n).astype(np.int32), st.integers(0, 50)),
    st.just(np.array(["text"])),
    st.just(np.zeros((12, 10, 25))),
)
#: values an array of the right shape is filled with, or one entry is replaced by
BAD_FLOATS = [np.nan, np.inf, -np.inf, 1e300, -1e308, 1.7976931348623157e308, 5e-324, 1e-310, 0.0, -0.0]
#: the valid array in another dtype: text, bytes, objects (pickled), complex, booleans, other numbers
DTYPE_CHANGES = [
    lambda a: a.astype(str), lambda a: a.astype("S6"), lambda a: a.astype(object),
    lambda a: a.astype(complex), lambda a: a + 1j, lambda a: a.astype(bool), lambda a: a.astype(np.float32),
    lambda a: a.astype(np.float16),
    lambda a: a.astype(np.longdouble), lambda a: a.astype(np.int64), lambda a: a.astype(np.uint8),
    lambda a: np.zeros(a.shape, "datetime64[s]"), lambda a: np.zeros(a.shape, "timedelta64[ms]"),
    lambda a: np.zeros(a.shape, [("x", "f8"), ("y", "i4")]), lambda a: np.zeros(a.shape, ("f8", (2,))),
    lambda a: np.array([{"a": 1}] * 3, dtype=object),
]  # fmt: skip
#: the valid array in another shape: more or fewer axes, axes swapped, rows dropped or repeated, empty
SHAPE_CHANGES = [
    lambda a: a[None], lambda a: a[..., None], lambda a: a.reshape(-1), lambda a: a.reshape(-1)[0],
    lambda a: a[:1], lambda a: a[:0], lambda a: a[..., :-1], lambda a: np.concatenate((a, a)),
    lambda a: np.swapaxes(a, 0, -1), lambda a: a[..., ::2], lambda a: np.concatenate((a, a), axis=-1),
]  # fmt: skip
#: how an array is written: np.save, np.savez (arr_0), compressed, another key, two keys
WRITERS = ["npy", "npz", "compressed", "other key", "two keys"]

PLANAR_PROMP, PLANAR_RAW, PANDA_PROMP = "planar promp_fits", "planar raw_demonstrations", "panda promp_fits"
#: layout -> (task, source, folder of the layout's root, subfolder, its files)
LAYOUTS = {
    PLANAR_PROMP: ("planar-reacher", "promp", "planar", "promp_fits",
                   ("contexts.npy", "promp_weights.npz", "angles.npz")),
    PLANAR_RAW: ("planar-reacher", "raw", "planar", "raw_demonstrations", ("contexts.npy", "samples.npz")),
    PANDA_PROMP: ("panda-reacher", "promp", "panda", "promp_fits",
                  ("contexts.npy", "promp_weights.npz", "joint.npz", "cartesian.npz", "geometric.npz",
                   "start_position.npy")),
}  # fmt: skip


def _built_in_demos(task, num_contexts: int = 6, num_demo_contexts: int = 3, num_demos: int = 4):
    """Contexts ``[6, c]`` (the first 3 with demonstrations), weights ``[3, 4, D]`` and the demonstrated
    trajectories ``[3, 4, T, dof]`` of the built-in dataset."""
    full = builtin_dataset(task)
    ids = full.demo_context_ids[:num_demo_contexts]
    others = np.setdiff1d(np.arange(len(full.contexts)), full.demo_context_ids)[: num_contexts - len(ids)]
    contexts = np.concatenate((full.contexts[ids], full.contexts[others]))
    return (
        contexts,
        full.weights[:num_demo_contexts, :num_demos],
        full.trajectories[:num_demo_contexts, :num_demos],
    )


@pytest.fixture(scope="module")
def original_folders():
    """Valid folders of both original layouts (planar: both subfolders; Panda), made from the built-in
    data with every derived array computed by the project's own code, as the importers check them."""
    root = Path(tempfile.mkdtemp(prefix="vigor-fuzz-original-"))
    arrays: dict[str, dict[str, np.ndarray]] = {}
    planar = get_task("planar-reacher")
    contexts, weights, trajectories = _built_in_demos(planar)
    features = np.broadcast_to(
        contexts[: len(weights), None, None, :], (*weights.shape[:2], planar.num_steps, 4)
    )
    arrays[PLANAR_PROMP] = {
        "contexts.npy": contexts, "promp_weights.npz": weights,
        "angles.npz": np.concatenate((planar.promp.rollout(weights), features), axis=-1),
    }  # fmt: skip
    arrays[PLANAR_RAW] = {"contexts.npy": contexts, "samples.npz": trajectories}
    panda = get_task("panda-reacher")
    contexts, weights, _ = _built_in_demos(panda)
    start = np.asarray(panda.promp.start_position, dtype=np.float64)
    moved = panda.with_start(start)
    C, N = weights.shape[:2]
    joints = moved.promp.rollout(weights)
    flat = joints.reshape(C * N, *joints.shape[2:])
    geometric = (
        type(panda)("geometric").with_start(start).descriptors(flat, np.repeat(contexts[:C], N, axis=0))
    )
    arrays[PANDA_PROMP] = {
        "contexts.npy": contexts.reshape(len(contexts), 2, 3), "promp_weights.npz": weights,
        "joint.npz": joints, "cartesian.npz": moved.end_effector_path(flat).numpy().reshape(C, N, -1, 3),
        "geometric.npz": geometric.numpy().reshape(C, N, -1, 4), "start_position.npy": start,
    }  # fmt: skip
    for layout, files in arrays.items():
        _, _, top, sub, _ = LAYOUTS[layout]
        (root / top / sub).mkdir(parents=True, exist_ok=True)
        for name, array in files.items():
            _write_array(
                root / top / sub / name,
                np.ascontiguousarray(array),
                "npy" if name.endswith(".npy") else "npz",
            )
    yield {"root": root, "arrays": arrays}
    shutil.rmtree(root, ignore_errors=True)


def _write_array(target: Path, array: np.ndarray, writer: str) -> None:
    """Write ``array`` to ``target`` (whatever its suffix: numpy would append its own to a name)."""
    with open(target, "wb") as handle:
        if writer == "npy":
            np.save(handle, array, allow_pickle=True)
        elif writer == "npz":
            np.savez(handle, array)
        elif writer == "compressed":
            np.savez_compressed(handle, array)
        elif writer == "other key":
            np.savez(handle, weights=array)
        else:
            np.savez(handle, array, array)


def _with_entry(array: np.ndarray, index: int, value: float) -> np.ndarray:
    changed = np.array(array, dtype=np.float64)
    changed.flat[index % changed.size] = value
    return changed


def _array_contents(valid: np.ndarray):
    """Generated arrays for a file whose valid content is ``valid``."""
    bad = st.sampled_from(BAD_FLOATS) | st.floats(allow_nan=True, allow_infinity=True)
    return st.one_of(
        ARRAYS,
        bad.map(lambda value: np.full(valid.shape, value)),
        st.tuples(st.integers(0, 10**6), bad).map(lambda case: _with_entry(valid, *case)),
        st.sampled_from(DTYPE_CHANGES).map(lambda change: change(valid)),
        st.sampled_from(SHAPE_CHANGES).map(lambda change: np.asarray(change(valid))),
        st.floats(-1e-6, 1e-6).map(lambda epsilon: valid + epsilon),  # the derived-array checks' tolerances
    )


@pytest.mark.parametrize("layout", [PLANAR_PROMP, PANDA_PROMP])
def test_weights_at_the_float_limit_are_one_line_without_a_warning(original_folders, tmp_path, layout):
    """A fuzz find: the Panda's rollout of such weights overflowed with a RuntimeWarning before the error."""
    task_name, source, top, sub, _ = LAYOUTS[layout]
    folder = tmp_path / top
    shutil.copytree(original_folders["root"] / top, folder)
    weights = original_folders["arrays"][layout]["promp_weights.npz"]
    _write_array(folder / sub / "promp_weights.npz", np.full(weights.shape, np.finfo(float).max), "npz")
    counts: dict[str, int] = {}
    task = get_task(task_name)
    assert expect_result_or_one_line(lambda: import_original(folder, task, source), counts, "weights") is None


def test_original_layout_importer(original_folders, fuzz_counts):
    root, arrays = original_folders["root"], original_folders["arrays"]
    tasks = {name: get_task(name) for name in ("planar-reacher", "panda-reacher")}
    for layout, (task, source, top, _, _) in LAYOUTS.items():  # the untouched folders import
        dataset = import_original(root / top, tasks[task], source)
        assert dataset.trajectories.shape[:2] == (3, 4), layout
    valid_bytes = {
        (layout, name): (root / top / sub / name).read_bytes()
        for layout, (_, _, top, sub, files) in LAYOUTS.items()
        for name in files
    }
    damaged = root / "damaged"
    file_cases = st.sampled_from(sorted(valid_bytes))
    contents = file_cases.flatmap(
        lambda case: st.tuples(
            st.just(case),
            st.one_of(
                st.tuples(
                    st.just("array"), _array_contents(arrays[case[0]][case[1]]), st.sampled_from(WRITERS)
                ),
                st.tuples(st.just("bytes"), st.binary(max_size=300)),
                st.tuples(st.just("mutated"), MUTATIONS),
                st.sampled_from([("delete",), ("folder",), ("empty",)]),
            ),
        )
    )

    @FUZZ
    @given(contents)
    def check(case):
        (layout, name), content = case
        task, source, top, sub, _ = LAYOUTS[layout]
        shutil.rmtree(damaged, ignore_errors=True)
        shutil.copytree(root / top, damaged)
        target = damaged / sub / name
        kind = content[0]
        if kind == "array":
            _write_array(target, content[1], content[2])
        elif kind == "bytes":
            target.write_bytes(content[1])
        elif kind == "mutated":
            target.write_bytes(_mutate(valid_bytes[(layout, name)], *content[1]))
        elif kind == "empty":
            target.write_bytes(b"")
        else:
            target.unlink()
            if kind == "folder":
                target.mkdir()
        expect_result_or_one_line(
            lambda: import_original(damaged, tasks[task], source), fuzz_counts, "original importer"
        )

    check()
    assert fuzz_counts["original importer"] >= CASES


def _values_around(kind: str, valid: str) -> list[str]:
    """Values at, inside and outside a field's declared range, of the wrong type and non-finite."""
    numbers = [-1, 0, 1, 2, 3, 5, 64, 10**6, 10**12, -(10**9), 0.5, 1.5, 0.95, 1e-12]
    if valid.startswith(("[", "(")):
        low, high = (part.strip("[]() ") for part in valid.split(","))
        for bound in (low, high):
            if bound not in ("-inf", "inf"):
                value = float(bound)
                numbers += [value, value - 1, value + 1, value - 1e-9, value + 1e-9]
    weird = ["nan", ".inf", "-.inf", "true", "null", "[1, 2]", "{a: 1}", "abc", "'5'", "", "1e400", "0x10"]
    choices = valid.split(", ") if kind == "choice" else []
    return [str(v) for v in numbers] + weird + choices + [c.upper() for c in choices]


FIELDS = [
    (method, key, kind, valid)
    for method in ("vigor", "drex", "bc-t", "bcgmm-t")
    for key, kind, valid, _ in settings_table(resolve_config("planar-reacher", method))
    if key not in ("task", "method", "data.demos")
]
#: every (field, value) pair there is: a hunt asking for more cases gets these
SET_CASES = sum(len(_values_around(kind, valid)) for _, _, kind, valid in FIELDS)


def test_set_values_and_the_config_schema(fuzz_counts):
    @FUZZ
    @given(
        st.sampled_from(FIELDS).flatmap(
            lambda f: st.tuples(st.just(f), st.sampled_from(_values_around(f[2], f[3])))
        )
    )
    def check(case):
        (method, key, _, _), value = case
        expect_result_or_one_line(
            lambda: resolve_config("planar-reacher", method, overrides=[f"{key}={value}"]),
            fuzz_counts,
            "--set",
        )

    check()
    assert fuzz_counts["--set"] >= min(CASES, SET_CASES)


YAML_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=12), children, max_size=4)
    ),
    max_leaves=20,
)
SECTION_KEYS = sorted({key.split(".")[0] for _, key, _, _ in FIELDS} | {key for _, key, _, _ in FIELDS})


def test_config_files(workspace, fuzz_counts):
    path = workspace["root"] / "config.yaml"

    @FUZZ
    @given(st.one_of(
        st.binary(max_size=300),
        YAML_VALUES.map(lambda v: yaml.safe_dump(v).encode()),
        st.dictionaries(st.sampled_from(SECTION_KEYS), YAML_VALUES, max_size=3).map(
            lambda v: yaml.safe_dump(_nest(v)).encode()
        ),
        st.just(b"a: &x [1, 2]\nb: *x\n"),
        st.just("é: 1\n".encode("latin-1")),
        st.integers(1, 3000).map(lambda depth: b"[" * depth + b"]" * depth),
    ))  # fmt: skip
    def check(content):
        path.write_bytes(content)
        expect_result_or_one_line(
            lambda: resolve_config("planar-reacher", "vigor", config_file=path), fuzz_counts, "--config"
        )

    check()


def _nest(values: dict) -> dict:
    nested: dict = {}
    for key, value in values.items():
        node = nested
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {}) if isinstance(node.get(part, {}), dict) else {}
        node[last] = value
    return nested


#: every file of a run directory and the readers that read it (``evaluate``: ``vigor evaluate``, which
#: also checks the checkpoint against metrics.csv; ``plot``: the learning curves of ``vigor plot``)
RUN_FILES = {
    "checkpoints/state.pt": ("evaluate", "checkpoint"),
    "config.yaml": ("evaluate", "config"),
    "metrics.csv": ("rows", "plot", "evaluate"),
    "timings.csv": ("timings",),
    "summary.json": ("summary",),
    ".lock": ("lock",),
}
#: what a table's cell becomes: text, numbers a float or an int may or may not take, other columns' names
CELLS = st.text(max_size=8) | st.sampled_from([
    "", "nan", "inf", "-inf", "1e308", "-1e308", "1e999", "\u00b2", "--1", "-0", "\u0661\u0662", " 1", "1_0",
    "0x10",
    "9" * 30, "iteration", "epoch", "wall_time_s", "train/success_rate", "a,b", '"', "\r",
])  # fmt: skip


def _table_edit(data: bytes, row: int, column: int, cell: str) -> bytes:
    """``data`` (a CSV table) with one cell (row 0: the header) replaced by ``cell``."""
    lines = list(csv.reader(io.StringIO(data.decode())))
    line = lines[row % len(lines)]
    line[column % len(line)] = cell
    buffer = io.StringIO()
    csv.writer(buffer).writerows(lines)
    return buffer.getvalue().encode()


def test_checkpoints_and_run_directories(workspace, fuzz_counts):
    source = workspace["run"]
    copy = workspace["root"] / "damaged"
    files = sorted(RUN_FILES)
    assert {
        str(p.relative_to(source)) for p in source.rglob("*") if p.is_file() and p.parent.name != "plots"
    } == set(files)
    originals = {name: (source / name).read_bytes() for name in files}
    task = get_task("planar-reacher")
    curves = workspace["root"] / "curves.png"

    def damages(name: str):
        kinds = [MUTATIONS, st.binary(max_size=300), st.none()]
        if name.endswith(".csv"):  # a structural edit: one cell of the header or of a row
            kinds.append(
                st.tuples(st.integers(0, 50), st.just(0) | st.integers(0, 50), CELLS)
            )  # 0: the index
        return st.one_of(*kinds)

    @FUZZ
    @given(
        st.sampled_from([(name, reader) for name in files for reader in RUN_FILES[name]]).flatmap(
            lambda case: st.tuples(st.just(case), damages(case[0]))
        )
    )
    def check(case):
        (name, reader), damage = case
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(source, copy)
        if damage is None:
            (copy / name).unlink()
        elif isinstance(damage, bytes):
            (copy / name).write_bytes(damage)
        elif len(damage) == 3:
            (copy / name).write_bytes(_table_edit(originals[name], *damage))
        else:
            (copy / name).write_bytes(_mutate(originals[name], *damage))
        run = RunDirectory(copy)

        def hold_lock():
            with run.lock():
                return True

        calls = {
            "evaluate": lambda: evaluate_run(run),
            "checkpoint": run.load_checkpoint,
            "config": lambda: read_run_config(run),
            "rows": run.read_rows,
            "plot": lambda: plot_learning_curves(
                run.read_rows("metrics.csv"), curves, ("success_rate", *task.headline_metrics)
            ),
            "timings": lambda: run.read_rows("timings.csv"),
            "summary": run.read_summary,
            "lock": hold_lock,
        }
        expect_result_or_one_line(calls[reader], fuzz_counts, "checkpoints and run directories")

    check()


#: tables the fuzzing above found read as valid, then crashing ``vigor plot`` (KeyError, ValueError of
#: ``float``) and ``vigor evaluate`` (ValueError of ``int``): an index column renamed, an index ``isdigit``
#: takes but ``int`` refuses
DAMAGED_TABLES = {
    "index column renamed": b"0,train/success_rate\n0,0.5\n",
    "index column misspelt": b"hteration,train/success_rate\n0,0.5\n",
    "another table's index column": b"epoch,train/success_rate\n0,0.5\n",
    "superscript index": "iteration,train/success_rate\n\u00b2,0.5\n".encode(),
    "doubled minus": b"iteration,train/success_rate\n--1,0.5\n",
}


@pytest.mark.parametrize("table", DAMAGED_TABLES.values(), ids=DAMAGED_TABLES.keys())
def test_a_table_with_a_damaged_index_is_one_line(tmp_path, table):
    (tmp_path / "metrics.csv").write_bytes(table)
    with pytest.raises(UserError, match=r"metrics.csv: (damaged header|line 2 is damaged)") as error:
        RunDirectory(tmp_path).read_rows()
    assert "\n" not in str(error.value)


def test_learning_curves_of_a_table_without_their_columns_draw_nothing(tmp_path):
    """Found by reading the code: ``plt.subplots`` of no panel raised ValueError."""
    plot_learning_curves([{"iteration": "0", "x": "1"}], tmp_path / "curves.png")
    assert not (tmp_path / "curves.png").exists()


# ------------------------------------------------------------------------------------------ sweeps
#: a valid spec (two methods, two variants: four groups of runs, each resolved when the spec loads)
SPEC = {
    "name": "fuzz", "description": "a valid spec", "out": "out", "set": ["evaluation.every=10"],
    "slurm": {"partition": "cpu", "time_min": 10},
    "grids": [{"tasks": ["planar-reacher"], "methods": ["bc-t", "vigor"], "seeds": [0, 1], "demos": "builtin",
               "set": ["iterations=2"], "variants": {"default": [], "small": ["data.num_train_contexts=2"]}}],
}  # fmt: skip
#: where a mutation of the valid spec changes a value (or deletes it, or adds an unknown key)
SPEC_PLACES = [
    ("name",), ("description",), ("out",), ("set",), ("set", 0), ("slurm",), ("slurm", "partition"),
    ("slurm", "time_min"), ("slurm", "unknown"), ("unknown",), ("grids",), ("grids", 0), ("grids", 1),
    ("grids", 0, "tasks"), ("grids", 0, "tasks", 0), ("grids", 0, "methods"), ("grids", 0, "methods", 1),
    ("grids", 0, "seeds"), ("grids", 0, "seeds", 0), ("grids", 0, "demos"),
    ("grids", 0, "demos", "planar-reacher"), ("grids", 0, "set"), ("grids", 0, "set", 0),
    ("grids", 0, "variants"), ("grids", 0, "variants", "default"), ("grids", 0, "variants", "small", 0),
    ("grids", 0, "variants", "new"), ("grids", 0, "unknown"),
]  # fmt: skip
DELETE = object()
#: values the schema must refuse (or take): wrong types, fractional, negative and huge seeds, names with
#: control characters, separators or a leading dot, unknown tasks and methods, huge seed ranges, bad overrides
SPEC_VALUES = st.one_of(
    YAML_VALUES,
    st.sampled_from([
        1.5, 2.0, -1, 2**32, 2**32 - 1, 2**64, 10**30, True, None, "", " ", [], {}, [[0]], "a\nb", "run\x00",
        "\x1b[31mred", "tab\there", "x\x7f", "a/b", "..", ".hidden", "x" * 101, "é", "no-such-task",
        "no-such-method", "planar-reacher", "panda-reacher", "box-pusher", "vigor", "drex", "bc-t", "gail",
        {"from": 0, "to": 10**9}, {"from": 5, "to": 1}, {"from": -1, "to": 2}, {"from": 0},
        {"from": 0, "to": 1.5},
        {"from": 0, "to": 20_000}, {"to": 3, "from": 2**32}, list(range(300)), [0, 0, 0], "~no-such-user/x",
        "/dev/null", "builtin", {"planar-reacher": "builtin"}, {"box-pusher": "builtin"}, "iterations=abc",
        "no.such.key=1", "=", "a=b=c", ["iterations=-1"], ["policy.num_components=0"], "seeds",
        {"partition": "a\nb"}, {"time_min": 0}, {"mem_gb": 1.5}, "builtin\n",
    ]),
    st.text(max_size=12),
)  # fmt: skip


def _edited(values, place: tuple, value):
    """A copy of ``values`` with the entry at ``place`` set to ``value`` (removed for :data:`DELETE`);
    a place whose parent is no longer a container is left as it is."""
    edited = deepcopy(values)
    node = edited
    for key in place[:-1]:
        try:
            node = node[key]
        except (KeyError, IndexError, TypeError):
            return edited
    last = place[-1]
    if isinstance(node, dict):
        if value is DELETE:
            node.pop(last, None)
        else:
            node[last] = value
    elif isinstance(node, list) and isinstance(last, int):
        if value is DELETE:
            del node[last : last + 1]
        elif last < len(node):
            node[last] = value
        else:
            node.append(value)
    return edited


def test_sweep_specs(tmp_path, monkeypatch, fuzz_counts):
    monkeypatch.chdir(tmp_path)  # a relative out stays inside the temporary folder (nothing is written)
    path = tmp_path / "spec.yaml"
    valid = yaml.safe_dump(SPEC).encode()
    path.write_bytes(valid)
    assert len(load_spec(path).runs) == 8  # the unmutated spec loads, every group resolved

    edits = st.lists(
        st.tuples(st.sampled_from(SPEC_PLACES), SPEC_VALUES | st.just(DELETE)), min_size=1, max_size=3
    )

    def edited(changes):
        values = SPEC
        for place, value in changes:
            values = _edited(values, place, value)
        return yaml.safe_dump(values, allow_unicode=True).encode()

    # the runs' overrides, each a config field at, inside and outside its range (resolving checks them)
    assignments = st.sampled_from(FIELDS).flatmap(
        lambda f: st.sampled_from(_values_around(f[2], f[3])).map(lambda value: f"{f[1]}={value}")
    )
    override_edits = st.tuples(st.sampled_from(list(OVERRIDE_PLACES.values())), assignments)

    @FUZZ
    @given(
        st.one_of(
            edits.map(edited),
            override_edits.map(lambda edit: edited([edit])),
            YAML_VALUES.map(lambda v: yaml.safe_dump(v).encode()),
            st.dictionaries(st.sampled_from(["name", "out", "set", "slurm", "grids", "description"]),
                            YAML_VALUES,
                            max_size=4).map(lambda v: yaml.safe_dump(v).encode()),
            MUTATIONS.map(lambda mutation: _mutate(valid, *mutation)),
            st.binary(max_size=300),
        ),
        st.booleans(),
    )  # fmt: skip
    def check(content, resolve):
        path.write_bytes(content)

        def load():
            try:
                spec = load_spec(path, resolve=resolve)
            except UserError as error:  # each problem names the spec file (spec.py, test_sweep_specs.py)
                assert str(error).startswith(f"{path}: "), str(error)
                raise
            return sweeps.states(spec)  # `vigor sweep status` of the spec (its runs are pending)

        expect_result_or_one_line(load, fuzz_counts, "sweep specs")

    check()
    assert fuzz_counts["sweep specs"] >= CASES


#: overrides in a spec that the fuzzing found refused without the spec file and the field, as options
#: (``--set '': expected key=value``)
BAD_OVERRIDES = {
    "empty": "",
    "no equals sign": "iterations",
    "an empty key": "=1",
    "a list": "iterations=[1]",
}
OVERRIDE_PLACES = {"set": ("set", 0), "grids[0]: set": ("grids", 0, "set", 0),
                   "grids[0]: variants.small": ("grids", 0, "variants", "small", 0)}  # fmt: skip


@pytest.mark.parametrize("field", list(OVERRIDE_PLACES))
@pytest.mark.parametrize("override", BAD_OVERRIDES.values(), ids=BAD_OVERRIDES.keys())
def test_a_bad_override_in_a_spec_names_the_file_and_the_field(tmp_path, field, override):
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(_edited(SPEC, OVERRIDE_PLACES[field], override)))
    for resolve in (False, True):
        with pytest.raises(UserError) as error:
            load_spec(path, resolve=resolve)
        assert str(error.value).startswith(f"{path}: {field}: {override!r}: "), str(error.value)
        assert "\n" not in str(error.value)


def _valid_summary(data: bytes) -> bool:
    """Whether ``data`` is a finished run's summary (independently of vigor's reader): a JSON mapping
    without NaN or infinity, whose train and test splits hold a finite success rate and a list of finite
    per-component rates, every other metric of a split a finite number or a list of them (``null`` only
    where ``non_finite`` lists it)."""

    def refuse(name):
        raise ValueError(name)

    try:
        summary = json.loads(data.decode("utf-8"), parse_constant=refuse)
    except (ValueError, RecursionError):
        return False
    if not isinstance(summary, dict):
        return False
    flagged = summary.get("non_finite", [])
    flagged = (
        set(flagged) if isinstance(flagged, list) and all(isinstance(f, str) for f in flagged) else set()
    )

    def number(value, where):
        if value is None:
            return where in flagged
        return type(value) in (int, float) and math.isfinite(value)

    for split in ("train", "test"):
        metrics = summary.get(split)
        if not isinstance(metrics, dict) or "success_rate" not in metrics:
            return False
        if not isinstance(metrics.get("success_rate_per_component"), list):
            return False
        for key, value in metrics.items():
            values = value if isinstance(value, list) else [value]
            suffix = (lambda i: f"[{i}]") if isinstance(value, list) else (lambda i: "")
            if not all(number(v, f"{split}.{key}{suffix(i)}") for i, v in enumerate(values)):
                return False
    return True


def _places(values, prefix: tuple = ()) -> list[tuple]:
    """Every entry of nested mappings and lists as a path of keys, and a new key of each mapping."""
    if isinstance(values, dict):
        items, new = list(values.items()), [(*prefix, "new")]
    elif isinstance(values, list):
        items, new = list(enumerate(values)), []
    else:
        return [prefix]
    return [*([prefix] if prefix else []), *new, *(p for k, v in items for p in _places(v, (*prefix, k)))]


def _structured_edit(suffix: str, data: bytes, index: int, value) -> bytes:
    """``data`` (JSON, YAML or a CSV table) with one of its entries (``index``, modulo their number)
    replaced by ``value``, or removed for :data:`DELETE`."""
    if suffix == ".csv":
        return _table_edit(data, index, index // 7, "" if value is DELETE else str(value)[:20])
    values = json.loads(data) if suffix == ".json" else yaml.safe_load(data)
    places = _places(values)
    edited = _edited(values, places[index % len(places)], value)
    if suffix == ".json":
        return json.dumps(edited).encode()
    return yaml.safe_dump(edited, sort_keys=False).encode()


@pytest.fixture(scope="module")
def sweep_dir():
    """A sweep's output root: of its spec's four runs two are done (config and summary, as
    ``tests/test_sweep_specs.py::fake_done``), one failed (its record), one resumable (a config, a
    checkpoint and a metrics table); the spec is recorded for ``vigor reproduce``."""
    root = Path(tempfile.mkdtemp(prefix="vigor-fuzz-sweep-"))
    spec_file = root / "spec.yaml"
    grid = {"tasks": ["planar-reacher"], "methods": ["bc-t"], "seeds": [0, 1, 2, 3]}
    spec_file.write_text(yaml.safe_dump({"name": "fuzz", "out": str(root / "out"), "grids": [grid]}))
    spec = load_spec(spec_file)
    done, other, failed, resumable = spec.runs
    for run in (done, other):
        RunDirectory(run.directory).write_config(run.config())
        test = {"success_rate": 0.25 + 0.01 * run.seed, "success_rate_per_component": [0.25, 0.125]}
        summary = {"task": run.task, "train": {"success_rate": 0.5, "success_rate_per_component": [0.5, 0.25],
                   "distance_to_boundary": 0.125}, "test": test, "expert": {"success_rate": 1.0}}  # fmt: skip
        (run.directory / "summary.json").write_text(json.dumps(summary, indent=2))
    records.record_failure(spec.out, failed, "ValueError: boom\nTraceback (most recent call last): ...", 1)
    RunDirectory(resumable.directory).write_config(resumable.config())
    (resumable.directory / "checkpoints").mkdir()
    (resumable.directory / "checkpoints" / "state.pt").write_bytes(b"\0")
    (resumable.directory / "metrics.csv").write_text("iteration,train/success_rate\n0,0.5\n1,0.25\n")
    records.record_spec(spec)
    expected = dict(zip((r.id for r in spec.runs), ("done", "done", "failed", "resumable"), strict=True))
    assert sweeps.states(spec) == expected
    files = {  # each damaged file -> the run it belongs to (None: the sweep's)
        done.directory / "summary.json": done, done.directory / "config.yaml": done,
        other.directory / "config.yaml": other, resumable.directory / "metrics.csv": resumable,
        records.failure_file(spec.out, failed): failed, records.bookkeeping(spec.out) / "sweep.json": None,
    }  # fmt: skip
    yield {"root": root, "spec": spec, "states": expected, "files": files}
    shutil.rmtree(root, ignore_errors=True)


def test_sweep_directories(sweep_dir, fuzz_counts):
    spec, pristine = sweep_dir["spec"], sweep_dir["states"]
    files = {path.relative_to(spec.out): run for path, run in sweep_dir["files"].items()}
    originals = {name: (spec.out / name).read_bytes() for name in files}
    damaged = sweep_dir["root"] / "damaged"
    figure_out = sweep_dir["root"] / "figures"
    summary_file = next(name for name in files if name.name == "summary.json")

    @FUZZ
    @given(
        st.sampled_from(sorted(files)),
        st.one_of(
            MUTATIONS.map(lambda m: ("mutated", m)),
            st.binary(max_size=300).map(lambda b: ("bytes", b)),
            YAML_VALUES.map(lambda v: ("bytes", json.dumps(v).encode())),
            st.tuples(st.just("edit"), st.integers(0, 10**4), YAML_VALUES | st.just(DELETE)),
            st.sampled_from([("delete",), ("folder",), ("bytes", b"")]),
        ),
        st.sampled_from([None] * 6 + ["figure6", "ablations-planar-vigor"]),  # a figure: 0.2 s, a quarter
    )  # fmt: skip
    def check(name, damage, figure):
        shutil.rmtree(damaged, ignore_errors=True)
        shutil.copytree(spec.out, damaged)
        target = damaged / name
        if damage[0] == "edit":  # one value of the file's structure replaced, removed or added
            content = _structured_edit(name.suffix, originals[name], *damage[1:])
        elif damage[0] == "mutated":
            content = _mutate(originals[name], *damage[1])
        else:
            content = damage[1] if damage[0] == "bytes" else None
        target.unlink()
        if content is not None:
            target.write_bytes(content)
        elif damage[0] == "folder":
            target.mkdir()
        fuzz_counts["sweep directories"] = fuzz_counts.get("sweep directories", 0) + 1
        count = {}  # the case is counted once, above; each reader below must keep the contract
        loaded = load_spec(spec.file, damaged, resolve=False)  # `vigor sweep status` of this folder
        states = expect_result_or_one_line(lambda: sweeps.states(loaded), count, "states")
        touched = files[name].id if files[name] is not None else None
        if states is not None:
            assert {k: v for k, v in states.items() if k != touched} == {
                k: v for k, v in pristine.items() if k != touched
            }, name  # one damaged file changes no other run's state
            if name == summary_file and (
                content is None or damage[0] == "folder" or not _valid_summary(content)
            ):
                assert states[touched] != "done", (name, content)
            if touched is not None and pristine[touched] == "failed":  # without its record: not started
                allowed = ("failed", "damaged") if content is not None else ("pending",)
                assert states[touched] in allowed, (states[touched], content)
        reports = expect_result_or_one_line(lambda: sweeps.reports(loaded), count, "reports")
        if reports is not None:
            rows = [sweeps.status_row(loaded, run, reports[run.id]) for run in loaded.runs]
            assert all(isinstance(cell, str) for row in rows for cell in row)
            sweeps.columns(["run", "state", "test success", "note"], rows)
            if states is not None:
                assert {k: r.state for k, r in reports.items()} == states
        done = expect_result_or_one_line(lambda: sweeps.summaries(loaded), count, "summaries")
        if done is not None and states is not None:
            assert set(done) == {k for k, v in states.items() if v == "done"}
        for run in loaded.runs:
            expect_result_or_one_line(lambda run=run: records.read_failure(damaged, run), count, "failures")
        expect_result_or_one_line(lambda: sweeps.todo(loaded), count, "todo")
        expect_result_or_one_line(lambda: records.recorded_spec(damaged), count, "recorded spec")
        if figure is not None:  # `vigor reproduce FIGURE --sweep-dir` (draws: a part of the cases only)
            expect_result_or_one_line(
                lambda: figures.reproduce(figure, damaged, figure_out), count, "reproduce"
            )

    check()
    assert fuzz_counts["sweep directories"] >= CASES


# ------------------------------------------------------------------------------------------ environments
ENV_IDS = list(vigor.envs.ENVIRONMENTS)
#: the Box Pusher simulates every finished episode (MuJoCo) and its steps cost more than a reacher's: 300
#: cases took 15 s against the planar reacher's 6 s (about 60% of them finish an episode); a third of the
#: cases keeps its target near the reachers' time and this file within its 4 minutes
ENV_CASES = {
    "vigor/PlanarReacher-v0": CASES,
    "vigor/PandaReacher-v0": CASES,
    "vigor/BoxPusher-v0": CASES // 3,
}
#: numbers an action or a context is made of: signed zeros, subnormals, huge, the extremes, non-finite
NUMBERS = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 5e-324, -1e-310, 1e-300, 0.5, -0.5, 1e300, -1e308, 1.7976931348623157e308, np.nan, np.inf]
)
#: ``numbers -> value`` in another dtype (the conversions numpy may refuse are in a lambda each)
DTYPES = [np.int8, np.int64, np.uint64, np.float16, np.float32, np.longdouble, np.complex128, bool, str, "S4",
          object, "datetime64[s]"]  # fmt: skip


def _as_dtype(values: list[float], dtype) -> np.ndarray:
    with np.errstate(all="ignore"):
        try:
            return np.array(values).astype(dtype)
        except (ValueError, OverflowError, TypeError):
            return np.array(values, dtype=object)


def _inputs(size: int):
    """Generated actions or contexts for a space of ``size`` numbers: right and wrong shapes, any dtype,
    lists, scalars, None, text, Python objects."""
    right = st.lists(NUMBERS, min_size=size, max_size=size)
    return st.one_of(
        NUMBERS.map(lambda v: np.full(size, v)),
        right.map(np.array),
        right,
        right.map(tuple),
        st.tuples(right, st.sampled_from(DTYPES)).map(lambda case: _as_dtype(*case)),
        right.map(lambda v: np.array(v)[None]),
        right.map(lambda v: np.array(v)[:, None]),
        st.lists(st.integers(0, 7), max_size=3).map(lambda shape: np.zeros(shape)),
        st.lists(NUMBERS, max_size=size + 2),
        NUMBERS, st.integers(-(2**70), 2**70), st.booleans(), st.none(), st.text(max_size=6),
        st.binary(max_size=6), st.complex_numbers(), st.just({}), st.just({"a": 1.0}), st.just([None] * size),
        st.just([[0.0], [0.0, 1.0]]), st.just([{}] * size), st.just({1.0, 2.0}),
        st.just(np.array([object()] * size)), st.just([10**30] * size),
        st.just(["0.1"] * size), st.just([0.0] * (size - 1) + ["x"]), st.just(np.zeros(size) + 1j),
    )  # fmt: skip


def _one_line_value_error(call):
    """``call()``, or None when it raised ``ValueError`` of one line (gymnasium's convention)."""
    try:
        return call()
    except ValueError as error:
        message = str(error)
        assert message and "\n" not in message and len(message) < 2000, message[:300]
        return None


def _assert_finite(observation, reward=0.0, info=None) -> None:
    assert np.isfinite(np.asarray(observation, dtype=np.float64)).all(), observation
    assert np.isfinite(np.asarray(reward, dtype=np.float64)).all(), reward
    if info and "metrics" in info:
        assert all(math.isfinite(value) for value in info["metrics"].values()), info["metrics"]


@pytest.fixture(scope="module")
def environments():
    """Each registered environment, made once."""
    return {env_id: gymnasium.make(env_id) for env_id in ENV_IDS}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_environment_steps_and_resets(environments, env_id, fuzz_counts):
    env = environments[env_id]
    task = env.unwrapped.task
    name = f"env {task.name}"
    size, steps = env.action_space.shape[0], task.num_steps
    operations = st.lists(
        st.one_of(
            st.tuples(st.just("step"), _inputs(size)),
            st.tuples(st.just("reset"), _inputs(task.context_dim)),
            st.tuples(st.just("run"), st.just(steps) | st.integers(1, steps), NUMBERS.filter(math.isfinite)),
        ),
        min_size=1, max_size=5,
    )  # fmt: skip
    running, ends = [False], [0]

    def start():
        observation, info = env.reset(seed=0)
        _assert_finite(observation)
        running[0] = True

    def step(action):
        observation, reward, terminated, truncated, info = env.step(action)
        _assert_finite(observation, reward, info)
        running[0] = not (terminated or truncated)

    def reset(context):
        observation, info = env.reset(options={"context": context})
        _assert_finite(observation)
        running[0] = True

    @settings(FUZZ, max_examples=ENV_CASES[env_id])
    @given(operations)
    def check(ops):
        fuzz_counts[name] = fuzz_counts.get(name, 0) + 1
        for op in ops:
            if not running[0]:
                start()
            if op[0] == "step":
                _one_line_value_error(lambda op=op: step(op[1]))
            elif op[0] == "reset":
                _one_line_value_error(lambda op=op: reset(op[1]))
            else:  # finite actions (clipped to the action space), at most up to the episode's end
                for _ in range(op[1]):
                    if running[0]:
                        step(np.full(size, op[2]))
                ends[0] += not running[0]

    check()
    assert fuzz_counts[name] >= ENV_CASES[env_id] and ends[0] > 0  # some episodes ended (their metrics)


@pytest.fixture(scope="module")
def vector_environments():
    return {task: VigorVecEnv(task, 3, seed=0) for task in ("planar-reacher", "panda-reacher", "box-pusher")}


def test_vector_environment(vector_environments, fuzz_counts):
    """A batch of three episodes, one row of its actions (or one episode's context) generated."""
    tasks = sorted(vector_environments)
    cases = st.sampled_from(tasks).flatmap(
        lambda task: st.tuples(
            st.just(task),
            st.sampled_from(["step", "context"]),
            st.integers(0, 2),
            _inputs(vector_environments[task].action_space.shape[0]),
            _inputs(vector_environments[task].task.context_dim),
            st.integers(0, 2 * vector_environments[task].task.num_steps),
        )
    )

    @FUZZ
    @given(cases)
    def check(case):
        task, kind, row, action, context, steps = case
        vec = vector_environments[task]
        size = vec.action_space.shape[0]
        fuzz_counts["vector env"] = fuzz_counts.get("vector env", 0) + 1
        if kind == "context":
            options = [{}, {}, {}]
            options[row] = {"context": context}
            vec.set_options(options)
        observations = _one_line_value_error(vec.reset)
        if observations is None:
            observations = vec.reset()
        _assert_finite(observations)
        for _ in range(steps):  # finite actions: every episode ends together, the next starts at once
            observations, rewards, dones, infos = vec.step(np.full((3, size), 0.25))
            _assert_finite(observations, rewards)
        rows = [np.zeros(size), np.zeros(size), np.zeros(size)]
        rows[row] = action
        for actions in (rows, _stacked(rows)):
            result = _one_line_value_error(lambda actions=actions: vec.step(actions))
            if result is not None:
                _assert_finite(result[0], result[1])
                assert all(math.isfinite(v) for info in result[3] for v in info.get("metrics", {}).values())

    check()
    assert fuzz_counts["vector env"] >= CASES


def _stacked(rows: list):
    """The rows as one array where numpy can make one, else the list itself."""
    try:
        return np.array(rows)
    except (ValueError, TypeError):
        return rows


def test_memory_stayed_bounded():
    """Runs after the targets (file order): the process never grew beyond the stated bound."""
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert peak_mb < MEMORY_BOUND_MB and math.isfinite(peak_mb)
