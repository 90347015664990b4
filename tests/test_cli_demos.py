"""`vigor demos generate | show | import-original` on small inputs."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from vigor.demos.dataset import load_dataset, save_dataset
from vigor.files import file_mode
from vigor.tasks import get_task


def vigor(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "vigor.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_generate_then_show(tmp_path):
    result = vigor(
        "demos",
        "generate",
        "planar-reacher",
        "--out",
        "synthetic.npz",
        "--contexts",
        "20",
        "--demo-contexts",
        "4",
        "--demos",
        "3",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    dataset = load_dataset(tmp_path / "synthetic.npz", get_task("planar-reacher"))
    assert dataset.trajectories.shape == (4, 3, 30, 5) and dataset.contexts.shape == (20, 4)
    shown = vigor("demos", "show", "synthetic.npz", "--plot", "demos.png", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert "expert success_rate" in shown.stdout and "1.0000" in shown.stdout
    assert "expert distinct_solutions" in shown.stdout
    assert (tmp_path / "demos.png").stat().st_size > 1000
    # readable by whoever may read a file this process creates (a temporary file's 0600 is not kept)
    assert (tmp_path / "synthetic.npz").stat().st_mode & 0o777 == file_mode()

    # descriptors of another variant: `train` takes such a file (and drops them), so `show` shows it
    linkwise = get_task("planar-reacher", "linkwise")
    dataset.descriptors = (
        linkwise.descriptors(
            dataset.trajectories.reshape(-1, 30, 5), np.repeat(dataset.demo_contexts, 3, axis=0)
        )
        .numpy()
        .reshape(4, 3, 30, -1)
    )
    save_dataset(dataset, tmp_path / "linkwise.npz")
    shown = vigor("demos", "show", "linkwise.npz", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert "[4, 3, 30, 20]" in shown.stdout


def test_import_original_and_train_on_it(tmp_path, human_planar):
    result = vigor(
        "demos",
        "import-original",
        str(human_planar),
        "--task",
        "planar-reacher",
        "--out",
        "human.npz",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    dataset = load_dataset(tmp_path / "human.npz", get_task("planar-reacher"))
    stored = np.load(human_planar / "promp_fits" / "promp_weights.npz")["arr_0"]
    np.testing.assert_array_equal(dataset.weights, stored)
    raw = vigor(
        "demos",
        "import-original",
        str(human_planar),
        "--task",
        "planar-reacher",
        "--out",
        "raw.npz",
        "--source",
        "raw",
        cwd=tmp_path,
    )
    assert raw.returncode == 0, raw.stderr
    trained = vigor(
        "train",
        "planar-reacher",
        "--demos",
        "raw.npz",
        "--iterations",
        "1",
        "--out",
        "run",
        "--set",
        "data.demonstrations=raw",
        "--set",
        "policy.samples_per_component=400",
        "--set",
        "evaluation.samples_per_component=10",
        cwd=tmp_path,
    )
    assert trained.returncode == 0, trained.stderr


def test_generate_box_pusher_with_the_defaults_writes_the_builtin_data(tmp_path):
    """With no count and no seed `demos generate` writes what `--demos builtin` trains on (the Box Pusher's:
    six demonstration contexts of its packaged file), not a fresh search of the expert; counts its
    expert cannot serve are one line."""
    from vigor.demos import builtin_dataset

    result = vigor("demos", "generate", "box-pusher", "--out", "b.npz", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    written, builtin = load_dataset(tmp_path / "b.npz"), builtin_dataset(get_task("box-pusher"))
    np.testing.assert_array_equal(written.trajectories, builtin.trajectories)
    np.testing.assert_array_equal(written.contexts, builtin.contexts)
    assert f"wrote b.npz: {builtin.trajectories.shape[0]} contexts" in result.stderr
    bad = vigor("demos", "generate", "box-pusher", "--out", "c.npz", "--contexts", "10", "--demo-contexts",
                "5", "--demos", "2", cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert (
        bad.stderr.strip().startswith("error: the box-pusher synthetic expert: ")
        and "multiple of 6" in bad.stderr
    )
    assert not (tmp_path / "c.npz").exists()
