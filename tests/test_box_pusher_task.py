"""The Box Pusher task: descriptors, metric, contexts, the shipped experts, a CLI run and the panda mode."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vigor.demos.builtin import builtin_dataset
from vigor.demos.dataset import load_dataset
from vigor.evaluation import evaluate_expert
from vigor.tasks import get_task
from vigor.tasks.box_pusher.figures import final_pose_figures
from vigor.tasks.box_pusher.scene import BOX_START
from vigor.tasks.box_pusher.task import (
    FORWARD_RANGE,
    KNOT_SPACING,
    RESIDUAL_LIMIT,
    ROTATION_SLOPE,
    SIDEWAYS_LIMIT,
    corner_distance,
    packaged_dataset_path,
    pose_metrics,
)

TASK = get_task("box-pusher")


def test_promp_and_shapes() -> None:
    assert TASK.promp.num_params == 14 and TASK.num_steps == 50 and TASK.num_features == 19
    zero = TASK.trajectories(torch.zeros(1, 14))
    np.testing.assert_allclose(zero[0].numpy(), np.tile(BOX_START[:2], (50, 1)))  # 0 = the box centre
    weights = torch.randn(7, 14, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    contexts = torch.as_tensor(TASK.sample_contexts(7, np.random.default_rng(0)))
    fast = TASK.rollout(weights, contexts)
    slow = TASK.descriptors(TASK.trajectories(weights), contexts)
    assert fast.shape == (7, 50, 19)
    torch.testing.assert_close(fast, slow)
    assert TASK.rollout(weights.float(), contexts.float()).dtype == torch.float32


def test_descriptors_by_hand() -> None:
    # the rod 10 cm behind the start centre, moving 1 cm per step along +y; the target 20 cm ahead, turned
    # by 90 degrees. Distances in units of 0.1 m.
    path = np.zeros((1, 50, 2))
    path[0, :, 0] = 0.4
    path[0, :, 1] = 0.01 * np.arange(50)
    context = np.array([[0.2, 0.0, math.pi / 2]])
    out = TASK.descriptors(path, context)[0].numpy()
    first = out[0]
    r = math.hypot
    start = [r(1.5, 0.5), r(0.5, 0.5), r(0.5, 0.5), r(1.5, 0.5), 1.5, r(1.0, 0.5), 0.5, r(1.0, 0.5)]
    np.testing.assert_allclose(first[:8], start, atol=1e-12)
    # target centre (0.7, 0) turned by 90 degrees: box-frame corners (+h,+h), (-h,+h), (-h,-h), (+h,-h)
    # lie at world offsets (-h,+h), (-h,-h), (+h,-h), (+h,+h); the front midpoint at (0, +h)
    target = [r(2.5, 0.5), r(2.5, 0.5), r(3.5, 0.5), r(3.5, 0.5), r(3.0, 0.5), 2.5, r(3.0, 0.5), 3.5]
    np.testing.assert_allclose(first[8:16], target, atol=1e-12)
    np.testing.assert_allclose(first[16:18], [1.0, 3.0], atol=1e-12)
    assert first[18] == 0.0
    np.testing.assert_allclose(out[1:, 18], (0.1 / KNOT_SPACING) ** 2)
    np.testing.assert_allclose(out[10, 16], math.hypot(1.0, 1.0))  # 10 cm along y after 10 steps


def test_corner_distance() -> None:
    pose = torch.tensor([[0.6, 0.1, 0.3]], dtype=torch.float64)
    assert corner_distance(pose, pose).item() == pytest.approx(0.0, abs=1e-15)
    shifted = pose + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    assert corner_distance(shifted, pose).item() == pytest.approx(0.01)
    # corners matched by identity: a quarter turn moves every corner onto its neighbour, one edge away
    turned = pose + torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64)
    assert corner_distance(turned, pose).item() == pytest.approx(0.1)
    small = pose + torch.tensor([0.0, 0.0, 0.2], dtype=torch.float64)
    assert corner_distance(small, pose).item() == pytest.approx(2 * 0.05 * math.sqrt(2) * math.sin(0.1))
    metrics = pose_metrics(
        torch.tensor([[0.7, 0.0, 0.0], [0.72, 0.0, 0.0]], dtype=torch.float64), [[0.2, 0.0, 0.0]] * 2
    )
    assert metrics["success_rate"].tolist() == [1.0, 0.0]
    np.testing.assert_allclose(metrics["distance_to_target"].numpy(), [0.0, 0.02], atol=1e-12)
    # off sideways by 0.03 m and turned by -0.1 rad from the target: both errors are magnitudes
    metrics = pose_metrics(torch.tensor([[0.7, 0.03, -0.1]], dtype=torch.float64), [[0.2, 0.0, 0.0]])
    np.testing.assert_allclose(metrics["position_error"].numpy(), [0.03], atol=1e-12)
    np.testing.assert_allclose(metrics["angle_error"].numpy(), [0.1], atol=1e-12)


def test_contexts_in_range_and_balanced() -> None:
    contexts = TASK.sample_contexts(600, np.random.default_rng(1))
    forward, sideways, rotation = contexts.T
    assert (forward >= FORWARD_RANGE[0]).all() and (forward <= FORWARD_RANGE[1]).all()
    assert (np.abs(sideways) <= SIDEWAYS_LIMIT).all()
    residual = rotation - ROTATION_SLOPE * sideways
    assert (np.abs(residual) <= RESIDUAL_LIMIT).all() and (np.abs(rotation) <= 0.6).all()
    # every block of 6: one context per residual third and side
    third = np.floor((residual + RESIDUAL_LIMIT) / (2 * RESIDUAL_LIMIT / 3)).astype(int)
    np.testing.assert_array_equal(third, np.arange(600) % 3)
    np.testing.assert_array_equal(np.sign(sideways), np.where((np.arange(600) // 3) % 2 == 0, 1, -1))


def test_shipped_dataset_succeeds() -> None:
    dataset = load_dataset(packaged_dataset_path(), TASK)
    assert len(dataset.contexts) == 36 and dataset.trajectories.shape == (36, 3, 50, 2)
    np.testing.assert_allclose(TASK.trajectories(dataset.weights).numpy(), dataset.trajectories)
    result = evaluate_expert(TASK, dataset.trajectories, dataset.demo_contexts)  # re-simulated
    assert result["success_rate"] == 1.0 and result["distinct_solutions"] >= 2
    builtin = builtin_dataset(TASK)  # the first balanced block of 6; the other 30 are test contexts
    assert builtin.trajectories.shape[0] == 6 and len(builtin.contexts) == 36
    np.testing.assert_array_equal(builtin.contexts, dataset.contexts)


def test_panda_tracks_a_straight_path_in_free_space() -> None:
    s = np.linspace(0.0, 1.0, 50)[:, None]
    path = np.array([0.35, -0.2]) + (10 * s**3 - 15 * s**4 + 6 * s**5) * [0.05, 0.4]  # 10 cm clear of the box
    result = TASK.simulate(path[None], mode="panda")
    assert np.abs(result.rod_path[0] - path).max() < 0.003
    np.testing.assert_allclose(result.final_pose[0], BOX_START, atol=1e-6)


def test_extra_plots(tmp_path: Path) -> None:
    from vigor.evaluation import PolicyEvaluation

    dataset = builtin_dataset(TASK)
    paths = dataset.trajectories[:2]  # [C=2, K=3, T, 2]: the demonstrations as component means
    metrics = {"distance_to_target": np.array([[0.01, 0.02, 0.03], [0.02, 0.01, 0.03]])}
    evaluation = PolicyEvaluation(metrics, paths, paths[:, :, None])
    files = final_pose_figures(TASK, evaluation, dataset.demo_contexts[:2], tmp_path, "test")
    assert [f.name for f in files] == [
        "test_final_poses.png",
        "test_executed_stage.png",
        "test_executed_panda.png",
    ]
    assert all(f.stat().st_size > 0 for f in files)


def test_cli_train_tiny(tmp_path: Path) -> None:
    settings = {
        "iterations": 2,
        "data.num_train_contexts": 2,
        "data.num_test_contexts": 1,
        "data.demos_per_context": 2,
        "policy.num_components": 2,
        "policy.samples_per_component": 130,
        "discriminator.num_discriminators": 1,
        "discriminator.layers": 1,
        "discriminator.channels": 8,
        "discriminator.max_epochs": 2,
        "evaluation.samples_per_component": 2,
    }
    arguments = [item for key, value in settings.items() for item in ("--set", f"{key}={value}")]
    result = subprocess.run(
        [sys.executable, "-m", "vigor.cli", "train", "box-pusher", "--out", "run", *arguments],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    run = tmp_path / "run"
    for name in ("config.yaml", "metrics.csv", "summary.json", "plots/test_policies.png"):
        assert (run / name).exists(), name


def test_the_simulations_use_the_runs_threads(monkeypatch):
    """The batched MuJoCo episodes run on the run's thread count (``--threads``, OMP_NUM_THREADS or the
    job's cores, as torch's), at most 8; ``VIGOR_SIM_THREADS`` overrides it, a bad value in one line."""
    from vigor.errors import UserError
    from vigor.tasks.box_pusher.task import _simulation_threads

    before = torch.get_num_threads()
    monkeypatch.delenv("VIGOR_SIM_THREADS", raising=False)
    try:
        torch.set_num_threads(1)
        assert _simulation_threads() == 1
        torch.set_num_threads(2)
        assert _simulation_threads() == 2
    finally:
        torch.set_num_threads(before)
    monkeypatch.setenv("VIGOR_SIM_THREADS", "3")
    assert _simulation_threads() == 3
    monkeypatch.setenv("VIGOR_SIM_THREADS", "many")
    with pytest.raises(UserError, match="VIGOR_SIM_THREADS='many'"):
        _simulation_threads()
