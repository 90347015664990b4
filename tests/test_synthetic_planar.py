"""The built-in synthetic Planar Reacher expert: success with margin, versatility, smoothness, determinism."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from vigor.tasks.planar_reacher import SPEC, PlanarReacher
from vigor.tasks.planar_reacher.expert import MODES, planar_expert

NUM_CONTEXTS = 20
NUM_DEMOS = 10
#: Means of the human raw demonstrations (12 contexts x 10 demos, ``../shared/datasets/vigor-human-demos``).
HUMAN_VELOCITY = 0.011
HUMAN_ACCELERATION = 0.0036
HUMAN_RAW = (
    Path(__file__).resolve().parents[2]
    / "shared/datasets/vigor-human-demos/planar_reacher/raw_demonstrations/samples.npz"
)
#: Distance from the target centres the demonstrations keep (the targets' radius is 0.5).
MARGIN = 0.3


@pytest.fixture(scope="module")
def task() -> PlanarReacher:
    return PlanarReacher()


@pytest.fixture(scope="module")
def demos(task):
    """Demonstrations for 20 random contexts, with their contexts."""
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(NUM_CONTEXTS, rng)
    return contexts, planar_expert(task, contexts, NUM_DEMOS, rng)


def _trajectory_sets(task, expert) -> dict[str, torch.Tensor]:
    """The ProMP rollouts and the raw trajectories (VIGOR can use either), each ``[C*N, T, 5]``."""
    return {
        "rollout": task.trajectories(expert.weights.reshape(-1, task.promp.num_params)),
        "raw": torch.as_tensor(expert.trajectories.reshape(-1, task.num_steps, 5)),
    }


def _mode_mean_paths(task, trajectories: torch.Tensor, num_contexts: int, num_demos: int) -> np.ndarray:
    """Mean end-effector path per context and mode, ``[C, modes, T, 2]`` (demo ``i`` has mode ``i % 3``)."""
    paths = task.end_effector_path(trajectories).numpy().reshape(num_contexts, num_demos, task.num_steps, 2)
    modes = np.arange(num_demos) % len(MODES)
    return np.stack([paths[:, modes == k].mean(axis=1) for k in range(min(len(MODES), num_demos))], axis=1)


def _pairwise_mode_distances(mean_paths: np.ndarray) -> np.ndarray:
    """Mean point-wise distance between the modes' mean paths, ``[C, pairs]``."""
    num_modes = mean_paths.shape[1]
    pairs = [(a, b) for a in range(num_modes) for b in range(a + 1, num_modes)]
    return np.stack(
        [np.linalg.norm(mean_paths[:, a] - mean_paths[:, b], axis=-1).mean(axis=-1) for a, b in pairs], axis=1
    )


def test_shapes_and_dtypes(task, demos):
    _, expert = demos
    assert expert.weights.shape == (NUM_CONTEXTS, NUM_DEMOS, task.promp.num_params)
    assert expert.trajectories.shape == (NUM_CONTEXTS, NUM_DEMOS, task.num_steps, 5)
    assert expert.weights.dtype == np.float64 and expert.trajectories.dtype == np.float64
    assert np.isfinite(expert.weights).all() and np.isfinite(expert.trajectories).all()
    # The arm starts at all-zero angles, like the task and the ProMP rollout.
    np.testing.assert_array_equal(expert.trajectories[:, :, 0], 0.0)


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_every_demonstration_succeeds_with_margin(task, demos, kind):
    contexts, expert = demos
    trajectories = _trajectory_sets(task, expert)[kind]
    batch_contexts = np.repeat(contexts, NUM_DEMOS, axis=0)
    metrics = task.metrics(trajectories, batch_contexts)
    assert metrics["success_rate"].min().item() == 1.0
    distances = task.target_distances(trajectories, batch_contexts)
    assert distances[..., 0].min(dim=1).values.max().item() < MARGIN
    assert distances[:, -1, 1].max().item() < MARGIN


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_success_survives_small_perturbations(task, demos, kind):
    """Offsetting every joint by 0.01 rad (the end effector moves by up to 0.15) keeps all demos a success."""
    contexts, expert = demos
    trajectories = _trajectory_sets(task, expert)[kind]
    batch_contexts = np.repeat(contexts, NUM_DEMOS, axis=0)
    for sign in (-1.0, 1.0):
        metrics = task.metrics(trajectories + sign * 0.01, batch_contexts)
        assert metrics["success_rate"].min().item() == 1.0


def test_extreme_contexts_succeed(task):
    """Targets three standard deviations away from their means are still reached."""
    rng = np.random.default_rng(7)
    contexts = np.array([0.5, 2.5, 0.5, -2.5]) + 1.5 * np.array(
        [[1, 1, 1, 1], [-1, -1, -1, -1], [1, -1, -1, 1], [-1, 1, 1, -1], [1, 1, -1, -1], [-1, -1, 1, 1]]
    )
    expert = planar_expert(task, contexts, 3, rng)
    batch_contexts = np.repeat(contexts, 3, axis=0)
    for trajectories in _trajectory_sets(task, expert).values():
        assert task.metrics(trajectories, batch_contexts)["success_rate"].min().item() == 1.0


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_modes_are_pairwise_distinct_on_every_context(task, demos, kind):
    _, expert = demos
    assert len(MODES) >= 3
    mean_paths = _mode_mean_paths(task, _trajectory_sets(task, expert)[kind], NUM_CONTEXTS, NUM_DEMOS)
    distances = _pairwise_mode_distances(mean_paths)
    assert distances.shape == (NUM_CONTEXTS, 3)
    assert distances.min() > task.versatility_threshold


def test_three_demos_already_cover_three_distinct_modes(task):
    rng = np.random.default_rng(3)
    contexts = task.sample_contexts(8, rng)
    expert = planar_expert(task, contexts, 3, rng)
    for trajectories in _trajectory_sets(task, expert).values():
        distances = _pairwise_mode_distances(_mode_mean_paths(task, trajectories, 8, 3))
        assert distances.min() > task.versatility_threshold


def test_modes_are_assigned_round_robin_and_vary_a_little(task, demos):
    """Every demo's nearest neighbour (same context) has its mode ``i % 3``; same-mode demos still differ."""
    _, expert = demos
    trajectories = _trajectory_sets(task, expert)["rollout"]
    paths = task.end_effector_path(trajectories).numpy().reshape(NUM_CONTEXTS, NUM_DEMOS, task.num_steps, 2)
    distances = np.linalg.norm(paths[:, :, None] - paths[:, None], axis=-1).mean(axis=-1)  # [C, N, N]
    modes = np.arange(NUM_DEMOS) % len(MODES)
    same_mode = modes[:, None] == modes[None, :]
    off_diagonal = ~np.eye(NUM_DEMOS, dtype=bool)
    within = distances[:, same_mode & off_diagonal]
    across = distances[:, ~same_mode]
    assert within.max() < across.min()
    assert within.min() > 0.01  # the jitter makes same-mode demos differ


def test_modes_differ_in_arm_configuration(task, demos):
    """Besides the path, the modes curl the arm differently (summed bend of joints 2-5, averaged)."""
    _, expert = demos
    modes = np.arange(NUM_DEMOS) % len(MODES)
    bend = expert.trajectories[..., 1:].sum(axis=-1).mean(axis=(0, 2))  # [N]
    mode_bend = np.array([bend[modes == k].mean() for k in range(len(MODES))])
    gaps = np.abs(mode_bend[:, None] - mode_bend[None, :])[np.triu_indices(len(MODES), k=1)]
    assert gaps.min() > 0.5


def test_human_reference_smoothness():
    """The reference means used below are those of the shipped human demonstrations."""
    if not HUMAN_RAW.exists():
        pytest.skip("human demonstrations not available")
    raw = torch.as_tensor(np.load(HUMAN_RAW)["arr_0"].reshape(-1, 30, 5))
    velocity = ((raw[:, 1:] - raw[:, :-1]) ** 2).mean().item()
    acceleration = ((raw[:, 2:] - 2 * raw[:, 1:-1] + raw[:, :-2]) ** 2).mean().item()
    assert velocity == pytest.approx(HUMAN_VELOCITY, rel=0.02)
    assert acceleration == pytest.approx(HUMAN_ACCELERATION, rel=0.02)


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_smoothness_is_like_the_human_demonstrations(task, demos, kind):
    contexts, expert = demos
    metrics = task.metrics(_trajectory_sets(task, expert)[kind], np.repeat(contexts, NUM_DEMOS, axis=0))
    velocity = metrics["velocity_penalty"].mean().item()
    acceleration = metrics["acceleration_penalty"].mean().item()
    assert HUMAN_VELOCITY / 3 <= velocity <= HUMAN_VELOCITY * 3
    assert HUMAN_ACCELERATION / 3 <= acceleration <= HUMAN_ACCELERATION * 3


def test_deterministic_given_rng(task):
    contexts = task.sample_contexts(4, np.random.default_rng(11))
    first = planar_expert(task, contexts, 5, np.random.default_rng(42))
    second = planar_expert(task, contexts, 5, np.random.default_rng(42))
    np.testing.assert_array_equal(first.weights, second.weights)
    np.testing.assert_array_equal(first.trajectories, second.trajectories)
    other = planar_expert(task, contexts, 5, np.random.default_rng(43))
    assert not np.array_equal(first.trajectories, other.trajectories)


def test_task_expert_uses_it(task):
    contexts = task.sample_contexts(2, np.random.default_rng(1))
    via_task = SPEC.expert(task, contexts, 4, np.random.default_rng(5))
    direct = planar_expert(task, contexts, 4, np.random.default_rng(5))
    np.testing.assert_array_equal(via_task.weights, direct.weights)
    np.testing.assert_array_equal(via_task.trajectories, direct.trajectories)


@pytest.mark.parametrize("num_demos", [1, 2])
def test_fewer_demos_than_modes(task, num_demos):
    contexts = task.sample_contexts(3, np.random.default_rng(2))
    expert = planar_expert(task, contexts, num_demos, np.random.default_rng(2))
    assert expert.weights.shape == (3, num_demos, task.promp.num_params)
    metrics = task.metrics(
        task.trajectories(expert.weights.reshape(-1, 25)), np.repeat(contexts, num_demos, 0)
    )
    assert metrics["success_rate"].min().item() == 1.0


def test_invalid_arguments(task):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError):
        planar_expert(task, np.zeros((3, 2)), 4, rng)
    with pytest.raises(ValueError):
        planar_expert(task, np.full((1, 4), np.nan), 4, rng)
    with pytest.raises(ValueError):
        planar_expert(task, np.zeros((1, 4)) + [0.5, 2.5, 0.5, -2.5], 0, rng)


def test_fast(task):
    """12 contexts x 10 demos (the paper's setting) in well under the few seconds allowed."""
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(12, rng)
    start = time.perf_counter()
    planar_expert(task, contexts, 10, rng)
    assert time.perf_counter() - start < 3.0
