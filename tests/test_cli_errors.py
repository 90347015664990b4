"""Bad input gives one line naming the file or option and exit status 2 (no traceback)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import save_dataset
from vigor.tasks import get_task


def vigor(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vigor.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def assert_one_line_error(result: subprocess.CompletedProcess, *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def small_dataset():
    return builtin_dataset(
        get_task("planar-reacher"), num_contexts=20, num_demo_contexts=6, demos_per_context=5
    )


def write_variant(path: Path, dataset, **changes) -> Path:
    arrays = {
        "task": np.array(dataset.task),
        "contexts": dataset.contexts,
        "demo_context_ids": dataset.demo_context_ids,
        "weights": dataset.weights,
        "trajectories": dataset.trajectories,
        "descriptors": dataset.descriptors,
        "source": np.array(dataset.source),
        "format_version": np.array(1),
    }
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def test_missing_demo_file(tmp_path):
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "nope.npz", cwd=tmp_path), "nope.npz")


def test_truncated_demo_file(tmp_path, small_dataset):
    save_dataset(small_dataset, tmp_path / "good.npz")
    data = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "cut.npz", cwd=tmp_path), "cut.npz")


def test_not_an_npz_file(tmp_path):
    (tmp_path / "text.npz").write_text("hello, not numpy\n")
    assert_one_line_error(vigor("train", "planar-reacher", "--demos", "text.npz", cwd=tmp_path), "text.npz")


def test_wrong_shapes(tmp_path, small_dataset):
    write_variant(tmp_path / "shape.npz", small_dataset, trajectories=small_dataset.trajectories[..., :4])
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "shape.npz", cwd=tmp_path), "shape.npz", "trajectories"
    )


def test_nan_values(tmp_path, small_dataset):
    weights = small_dataset.weights.copy()
    weights[0, 0, 3] = np.nan
    write_variant(tmp_path / "nan.npz", small_dataset, weights=weights)
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "nan.npz", cwd=tmp_path), "nan.npz", "NaN"
    )


def test_dataset_of_another_task(tmp_path, small_dataset):
    write_variant(tmp_path / "other.npz", small_dataset, task=np.array("panda-reacher"))
    assert_one_line_error(
        vigor("train", "planar-reacher", "--demos", "other.npz", cwd=tmp_path), "other.npz", "panda-reacher"
    )


def test_unknown_set_key(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--set", "policy.num_componentz=3", cwd=tmp_path),
        "policy.num_componentz",
    )


def test_bad_set_value_and_unknown_task(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--set", "policy.kl_bound=abc", cwd=tmp_path), "policy.kl_bound"
    )
    assert_one_line_error(vigor("train", "no-such-task", cwd=tmp_path), "no-such-task")


def test_missing_config_file_and_run_dir(tmp_path):
    assert_one_line_error(
        vigor("train", "planar-reacher", "--config", "nope.yaml", cwd=tmp_path), "nope.yaml"
    )
    assert_one_line_error(vigor("evaluate", "no_run", cwd=tmp_path), "no_run")
    assert_one_line_error(vigor("demos", "show", "missing.npz", cwd=tmp_path), "missing.npz")


def test_existing_run_directory_is_not_overwritten(tmp_path):
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    assert_one_line_error(vigor("train", "planar-reacher", "--out", "run", cwd=tmp_path), "run", "--resume")
