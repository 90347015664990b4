"""ProMP rollouts, descriptors and metrics of the Planar Reacher against the original data (oracles)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from vigor.promp import ProMP, linspace_centres
from vigor.tasks.planar_reacher import PlanarReacher, forward_kinematics
from vigor.tasks.two_target import two_target_metrics


def load(folder, name):
    return np.load(folder / name)["arr_0"]


def test_promp_rollout_reproduces_shipped_angles(human_planar):
    task = PlanarReacher()
    weights = load(human_planar, "promp_fits/promp_weights.npz")  # [12, 10, 25]
    angles = load(human_planar, "promp_fits/angles.npz")[..., :5]
    rollout = task.promp.rollout(weights)
    assert rollout.shape == (12, 10, 30, 5)
    np.testing.assert_allclose(rollout, angles, rtol=0, atol=1e-9)
    # torch and numpy paths agree
    np.testing.assert_allclose(task.promp.rollout(torch.as_tensor(weights)).numpy(), rollout, atol=1e-12)


def test_ridge_fit_inverts_rollout(human_planar):
    task = PlanarReacher()
    weights = load(human_planar, "promp_fits/promp_weights.npz").reshape(-1, 25)
    refit = task.promp.fit(task.promp.rollout(weights), ridge=1e-12)
    np.testing.assert_allclose(refit, weights, atol=1e-6)


@pytest.mark.parametrize("variant", ["geometric", "linkwise", "angles"])
def test_descriptors_reproduce_shipped_files(human_planar, variant):
    angles_file = load(human_planar, "promp_fits/angles.npz")
    contexts = np.load(human_planar / "promp_fits/contexts.npy")[:12]
    reference = angles_file if variant == "angles" else load(human_planar, f"promp_fits/{variant}.npz")
    task = PlanarReacher(variant)
    descriptors = task.descriptors(angles_file[..., :5].reshape(-1, 30, 5), np.repeat(contexts, 10, axis=0))
    np.testing.assert_allclose(descriptors.numpy().reshape(reference.shape), reference, rtol=0, atol=1e-9)


def test_metrics_reproduce_raw_csv(human_planar):
    """The metrics of the raw demonstrations print exactly as the original's reference CSV (which stores
    numpy's default 8-digit rendering, so equality of the printed arrays is the tightest possible check)."""
    task = PlanarReacher()
    raw = load(human_planar, "raw_demonstrations/angles.npz")
    contexts = np.load(human_planar / "raw_demonstrations/contexts.npy")[:12]
    metrics = task.metrics(raw[..., :5].reshape(-1, 30, 5), np.repeat(contexts, 10, axis=0))
    columns = {
        "velocity_penalty": "velocity_penalty",
        "acceleration_penalty": "acceleration_penalty",
        "distance_to_centers": "distance_to_center",
        "distance_to_boundaries": "distance_to_boundary",
    }
    with (human_planar / "planar_reacher__raw.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 12
    for column, key in columns.items():
        ours = metrics[key].numpy().reshape(12, 10)
        for i, row in enumerate(rows):
            assert str(ours[i]) == row[column], (column, i)
            reference = np.array(row[column].strip("[]").split(), dtype=float)
            np.testing.assert_allclose(ours[i], reference, rtol=0, atol=5e-9)
    assert metrics["success_rate"].mean() == 1.0


def test_geometric_descriptor_example_values(human_planar):
    """The spec's worked example: context 0, demo 0 at t=0 and t=29."""
    reference = load(human_planar, "promp_fits/geometric.npz")[0, 0]
    np.testing.assert_allclose(reference[0], [4.5144, 4.2413, 0, 0], atol=1e-4)
    np.testing.assert_allclose(reference[29], [4.2382, 0.2549, 0.0130, 0.0111], atol=1e-4)


def test_forward_kinematics_hand_computed():
    points = forward_kinematics(
        torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0], [np.pi / 2, -np.pi / 2, 0, 0, 0]], dtype=torch.float64)
    )
    np.testing.assert_allclose(points[0, -1].numpy(), [5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(points[1, 1].numpy(), [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(points[1, -1].numpy(), [4.0, 1.0], atol=1e-12)


def test_metrics_success_needs_both_targets():
    task = PlanarReacher()
    # Straight arm: end effector at (5, 0) for all steps; put target 2 there and target 1 far away.
    trajectories = torch.zeros(2, 30, 5, dtype=torch.float64)
    contexts = torch.tensor([[5.0, 0.2, 5.0, -0.2], [0.5, 2.5, 5.0, 0.0]], dtype=torch.float64)
    metrics = task.metrics(trajectories, contexts)
    assert metrics["success_rate"].tolist() == [1.0, 0.0]
    np.testing.assert_allclose(metrics["distance_to_center"].numpy()[0], 0.4, atol=1e-12)
    expected = np.hypot(4.5, 2.5) - 0.5
    np.testing.assert_allclose(metrics["distance_to_boundary"].numpy()[1], expected, atol=1e-12)


def test_promp_validates_arguments():
    with pytest.raises(ValueError, match="centres"):
        ProMP(
            num_basis=5,
            num_dof=2,
            num_steps=10,
            centres=linspace_centres(0, 1, 5),
            width=0.01,
            num_zero_bases=2,
        )
    promp = ProMP(num_basis=3, num_dof=2, num_steps=10, centres=linspace_centres(0, 1, 3), width=0.01)
    with pytest.raises(ValueError, match="trajectories"):
        promp.fit(np.zeros((4, 11, 2)))
    basis = promp.basis
    np.testing.assert_allclose(basis.sum(1), 1.0, atol=1e-12)  # normalised, no zero bases


def test_contexts_follow_the_paper_distribution():
    contexts = PlanarReacher().sample_contexts(20000, np.random.default_rng(0))
    np.testing.assert_allclose(contexts.mean(0), [0.5, 2.5, 0.5, -2.5], atol=0.02)
    np.testing.assert_allclose(contexts.std(0), 0.5, atol=0.02)


def test_fast_rollout_equals_trajectories_then_descriptors():
    task = PlanarReacher()
    generator = torch.Generator().manual_seed(0)
    weights = torch.randn(50, 25, generator=generator, dtype=torch.float64)
    contexts = torch.as_tensor(task.sample_contexts(50, np.random.default_rng(0)))
    slow = task.descriptors(task.trajectories(weights), contexts)
    torch.testing.assert_close(task.rollout(weights, contexts), slow, atol=1e-12, rtol=0)
    joints = task.promp.rollout_dof_major(weights)
    torch.testing.assert_close(joints.permute(1, 2, 0), task.trajectories(weights), atol=1e-12, rtol=0)


def test_two_target_metrics_count_target_1_at_any_step_and_target_2_at_the_last_step_only() -> None:
    """Distances written out by hand (radius 0.5): target 1 is reached at step 2 of 5 in every row; target
    2 is passed through at step 2 but left (row 0), ended just outside (row 1) or just inside (row 2)."""
    radius = 0.5
    distance_1 = torch.tensor([[2.0, 1.0, 0.3, 1.0, 2.0]]).expand(3, -1)
    distance_2 = torch.tensor(
        [[3.0, 1.0, 0.2, 1.0, 0.8], [3.0, 2.0, 1.0, 0.7, 0.51], [3.0, 2.0, 1.0, 0.7, 0.49]]
    )
    trajectories = torch.zeros(3, 5, 2)
    metrics = two_target_metrics(distance_1, distance_2, radius, trajectories)
    assert metrics["success_rate"].tolist() == [0.0, 0.0, 1.0]
    torch.testing.assert_close(metrics["distance_to_boundary"], torch.tensor([0.3, 0.01, 0.0]))
    torch.testing.assert_close(metrics["distance_to_center"], torch.tensor([1.1, 0.81, 0.79]))
