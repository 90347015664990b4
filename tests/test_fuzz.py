"""Property-based fuzzing of every input the command line reads: dataset files, the original-layout importer,
``--set`` values and the config schema, ``--config`` files, checkpoints and run directories.

The contract for every generated input: a result, or exactly one ``UserError`` whose message is one line
(what the CLI prints as ``error: ...`` with exit status 2); never another exception, never a hang (no
input may take longer than :data:`DEADLINE`), never more memory than stated. Each target counts its
cases; the counts are printed at the end of the test session.
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import tempfile
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vigor.config import settings_table
from vigor.demos import builtin_dataset
from vigor.demos.dataset import DemoDataset, load_dataset, save_dataset
from vigor.demos.original import import_original
from vigor.errors import UserError
from vigor.runner import evaluate_run, resolve_config, train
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


def expect_result_or_one_line(call, counter: dict, name: str):
    """Run ``call``: a result, or one ``UserError`` of one line."""
    counter[name] = counter.get(name, 0) + 1
    try:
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
FOLDER_FILES = ["contexts.npy", "promp_weights.npz", "angles.npz"]


def test_original_layout_importer(workspace, fuzz_counts):
    task = get_task("planar-reacher")
    dataset = workspace["dataset"]
    folder = workspace["root"] / "original"

    @FUZZ
    @given(st.sampled_from(FOLDER_FILES), st.one_of(ARRAYS, st.binary(max_size=200), st.none()),
           st.sampled_from(["promp", "raw", "other"]))  # fmt: skip
    def check(name, content, source):
        shutil.rmtree(folder, ignore_errors=True)
        fits = folder / "promp_fits"
        fits.mkdir(parents=True)
        angles = np.concatenate(
            (dataset.trajectories, np.broadcast_to(dataset.contexts[:3, None, None, :], (3, 4, 30, 4))), -1
        )
        np.save(fits / "contexts.npy", dataset.contexts)
        np.savez(fits / "promp_weights.npz", dataset.weights)
        np.savez(fits / "angles.npz", angles)
        target = fits / name
        if content is None:
            target.unlink()
        elif isinstance(content, bytes):
            target.write_bytes(content)
        elif name.endswith(".npz"):
            np.savez(target, content)
        else:
            np.save(target, content)
        expect_result_or_one_line(
            lambda: import_original(folder, task, source), fuzz_counts, "original importer"
        )

    check()


def _values_around(kind: str, valid: str):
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
    return st.sampled_from([str(v) for v in numbers] + weird + choices + [c.upper() for c in choices])


FIELDS = [
    (method, key, kind, valid)
    for method in ("vigor", "drex", "bc-t", "bcgmm-t")
    for key, kind, valid, _ in settings_table(resolve_config("planar-reacher", method))
    if key not in ("task", "method", "data.demos")
]


def test_set_values_and_the_config_schema(fuzz_counts):
    @FUZZ
    @given(st.sampled_from(FIELDS).flatmap(lambda f: st.tuples(st.just(f), _values_around(f[2], f[3]))))
    def check(case):
        (method, key, _, _), value = case
        expect_result_or_one_line(
            lambda: resolve_config("planar-reacher", method, overrides=[f"{key}={value}"]),
            fuzz_counts,
            "--set",
        )

    check()
    assert fuzz_counts["--set"] >= CASES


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


def test_checkpoints_and_run_directories(workspace, fuzz_counts):
    source = workspace["run"]
    copy = workspace["root"] / "damaged"
    files = ["checkpoints/state.pt", "config.yaml", "metrics.csv"]
    originals = {name: (source / name).read_bytes() for name in files}

    @FUZZ
    @given(st.sampled_from(files), MUTATIONS, st.sampled_from(["evaluate", "rows", "checkpoint"]))
    def check(name, mutation, reader):
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(source, copy)
        (copy / name).write_bytes(_mutate(originals[name], *mutation))
        run = RunDirectory(copy)
        calls = {
            "evaluate": lambda: evaluate_run(run),
            "rows": run.read_rows,
            "checkpoint": run.load_checkpoint,
        }
        expect_result_or_one_line(calls[reader], fuzz_counts, "checkpoints and run directories")

    check()


def test_memory_stayed_bounded():
    """Runs after the targets (file order): the process never grew beyond the stated bound."""
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    assert peak_mb < MEMORY_BOUND_MB and math.isfinite(peak_mb)
