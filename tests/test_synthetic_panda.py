"""The built-in synthetic Panda Reacher expert: success with margin, limits, versatility, smoothness,
determinism."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from vigor.tasks.panda_reacher import SPEC, TARGET_CENTRES, TARGET_RADIUS, PandaReacher
from vigor.tasks.panda_reacher.expert import MARGIN_RADIUS, MODES, mode_labels, panda_expert
from vigor.tasks.panda_reacher.kinematics import JOINT_LIMITS, START_POSITION, grasp_target

NUM_CONTEXTS = 12
NUM_DEMOS = 10
#: Maxima over steps of the per-step means over joints of (dq)^2 and (d^2 q)^2 in the original Panda data.
HUMAN_MAX_VELOCITY = 0.055
HUMAN_MAX_ACCELERATION = 0.0098
#: Modes count as different when their mean grasp-target paths are on average this far apart (m): the
#: task's versatility threshold, twice the target radius (a path inside one target sphere is not distinct).
MODE_DISTANCE = 0.1


@pytest.fixture(scope="module")
def task() -> PandaReacher:
    return PandaReacher()


@pytest.fixture(scope="module")
def demos(task):
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(NUM_CONTEXTS, rng)
    return contexts, panda_expert(task, contexts, NUM_DEMOS, rng)


def _trajectory_sets(task, expert) -> dict[str, np.ndarray]:
    """ProMP rollouts and raw trajectories, each ``[C*N, T, 6]``."""
    return {
        "rollout": task.promp.rollout(expert.weights.reshape(-1, task.promp.num_params)),
        "raw": expert.trajectories.reshape(-1, task.num_steps, 6),
    }


def _target_distances(trajectories: np.ndarray, contexts: np.ndarray, num_demos: int) -> np.ndarray:
    """``[B, T, 2]`` grasp-target distances to both target centres (own FK, not the task's)."""
    positions = grasp_target(trajectories).numpy()
    centres = np.repeat(contexts, num_demos, axis=0).reshape(-1, 1, 2, 3)
    return np.linalg.norm(positions[:, :, None] - centres, axis=-1)


def _mode_mean_paths(trajectories: np.ndarray, num_contexts: int, num_demos: int) -> np.ndarray:
    paths = grasp_target(trajectories).numpy().reshape(num_contexts, num_demos, -1, 3)
    modes = mode_labels(num_demos)
    return np.stack([paths[:, modes == k].mean(axis=1) for k in range(min(len(MODES), num_demos))], axis=1)


def _pairwise(mean_paths: np.ndarray) -> np.ndarray:
    pairs = itertools.combinations(range(mean_paths.shape[1]), 2)
    return np.stack(
        [np.linalg.norm(mean_paths[:, a] - mean_paths[:, b], axis=-1).mean(-1) for a, b in pairs], axis=1
    )


def test_shapes_and_start(task, demos):
    _, expert = demos
    assert expert.weights.shape == (NUM_CONTEXTS, NUM_DEMOS, 48)
    assert expert.trajectories.shape == (NUM_CONTEXTS, NUM_DEMOS, 50, 6)
    assert expert.weights.dtype == np.float64 and expert.trajectories.dtype == np.float64
    assert np.isfinite(expert.weights).all() and np.isfinite(expert.trajectories).all()
    np.testing.assert_array_equal(expert.trajectories[:, :, 0], np.broadcast_to(START_POSITION, (12, 10, 6)))
    # the rollout starts near the start configuration too (the zero bases: up to 0.015 rad)
    rollout = _trajectory_sets(task, expert)["rollout"]
    assert np.abs(rollout[:, 0] - START_POSITION).max() < 0.02


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_every_demonstration_succeeds_with_margin(task, demos, kind):
    contexts, expert = demos
    trajectories = _trajectory_sets(task, expert)[kind]
    distances = _target_distances(trajectories, contexts, NUM_DEMOS)
    assert distances[..., 0].min(axis=1).max() <= MARGIN_RADIUS < TARGET_RADIUS
    assert distances[:, -1, 1].max() <= MARGIN_RADIUS
    # target 1 is reached around the middle of the motion, target 2 is held at the end
    first_visit = (distances[..., 0] <= TARGET_RADIUS).argmax(axis=1)
    assert 10 <= first_visit.min() and first_visit.max() <= 35
    assert (distances[:, -4:, 1] <= TARGET_RADIUS).all()
    metrics = task.metrics(trajectories, np.repeat(contexts, NUM_DEMOS, 0))
    assert metrics["success_rate"].min().item() == 1.0


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_joints_stay_within_limits(task, demos, kind):
    _, expert = demos
    trajectories = _trajectory_sets(task, expert)[kind]
    assert (trajectories >= JOINT_LIMITS[:, 0] + 0.02).all()
    assert (trajectories <= JOINT_LIMITS[:, 1] - 0.02).all()


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_smooth_like_the_original_data(task, demos, kind):
    _, expert = demos
    trajectories = _trajectory_sets(task, expert)[kind]
    velocity = (np.diff(trajectories, axis=1) ** 2).mean(axis=-1)  # [B, T-1]
    acceleration = (np.diff(trajectories, n=2, axis=1) ** 2).mean(axis=-1)
    assert velocity.max() <= HUMAN_MAX_VELOCITY and acceleration.max() <= HUMAN_MAX_ACCELERATION
    assert velocity.mean() > 1e-4  # and the arm does move


@pytest.mark.parametrize("kind", ["rollout", "raw"])
def test_three_distinct_modes_on_every_context(task, demos, kind):
    _, expert = demos
    assert len(MODES) >= 3
    assert MODE_DISTANCE == task.versatility_threshold
    mean_paths = _mode_mean_paths(_trajectory_sets(task, expert)[kind], NUM_CONTEXTS, NUM_DEMOS)
    distances = _pairwise(mean_paths)
    assert distances.shape == (NUM_CONTEXTS, 3)
    assert distances.min() > MODE_DISTANCE


def test_demos_cluster_by_mode(task, demos):
    """Every demo is closer to all same-mode demos of its context than to any demo of another mode."""
    _, expert = demos
    paths = grasp_target(_trajectory_sets(task, expert)["rollout"]).numpy().reshape(12, 10, 50, 3)
    distances = np.linalg.norm(paths[:, :, None] - paths[:, None], axis=-1).mean(axis=-1)
    modes = mode_labels(NUM_DEMOS)
    same = modes[:, None] == modes[None, :]
    within = distances[:, same & ~np.eye(NUM_DEMOS, dtype=bool)]
    across = distances[:, ~same]
    assert within.max() < across.min()
    assert across.min() > MODE_DISTANCE
    assert within.min() > 0.005  # the jitter makes same-mode demos differ


def test_extreme_contexts_succeed(task):
    """All 64 corners of the context box (every target coordinate 0.1 m off its nominal value)."""
    contexts = TARGET_CENTRES + 0.1 * np.array(list(itertools.product([-1.0, 1.0], repeat=6)))
    expert = panda_expert(task, contexts, 3, np.random.default_rng(5))
    for trajectories in _trajectory_sets(task, expert).values():
        distances = _target_distances(trajectories, contexts, 3)
        assert distances[..., 0].min(axis=1).max() <= MARGIN_RADIUS
        assert distances[:, -1, 1].max() <= MARGIN_RADIUS
    assert _pairwise(_mode_mean_paths(_trajectory_sets(task, expert)["rollout"], 64, 3)).min() > MODE_DISTANCE


def test_deterministic_given_rng(task):
    contexts = task.sample_contexts(3, np.random.default_rng(11))
    first = panda_expert(task, contexts, 4, np.random.default_rng(42))
    second = panda_expert(task, contexts, 4, np.random.default_rng(42))
    np.testing.assert_array_equal(first.weights, second.weights)
    np.testing.assert_array_equal(first.trajectories, second.trajectories)
    other = panda_expert(task, contexts, 4, np.random.default_rng(43))
    assert not np.array_equal(first.trajectories, other.trajectories)


def test_task_expert_uses_it(task):
    contexts = task.sample_contexts(2, np.random.default_rng(1))
    via_task = SPEC.expert(task, contexts, 3, np.random.default_rng(5))
    direct = panda_expert(task, contexts, 3, np.random.default_rng(5))
    np.testing.assert_array_equal(via_task.weights, direct.weights)


@pytest.mark.parametrize("num_demos", [1, 2])
def test_fewer_demos_than_modes(task, num_demos):
    contexts = task.sample_contexts(3, np.random.default_rng(2))
    expert = panda_expert(task, contexts, num_demos, np.random.default_rng(2))
    assert expert.weights.shape == (3, num_demos, 48)
    rollout = task.promp.rollout(expert.weights.reshape(-1, 48))
    assert task.metrics(rollout, np.repeat(contexts, num_demos, 0))["success_rate"].min().item() == 1.0


def test_mode_labels():
    np.testing.assert_array_equal(mode_labels(7), [0, 1, 2, 0, 1, 2, 0])


def test_rejects_bad_input(task):
    with pytest.raises(ValueError):
        panda_expert(task, np.zeros((2, 4)), 3, np.random.default_rng(0))
    with pytest.raises(ValueError):
        panda_expert(task, task.sample_contexts(2, np.random.default_rng(0)), 0, np.random.default_rng(0))
