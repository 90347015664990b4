"""Best-component ranking, per-component sorting and the versatility measure."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from vigor.evaluation import (
    best_component,
    count_distinct,
    distinct_solutions,
    evaluate_component_means,
    evaluate_expert,
    evaluate_policies,
    evaluate_splits,
    sorted_components,
    split_summary,
)
from vigor.policy.gmm import GaussianMixtures
from vigor.tasks import get_task, task_spec


def test_best_component_is_per_metric():
    success = np.array([[0.1, 0.9, 0.5], [1.0, 0.0, 0.2]])
    distance = np.array([[0.3, 0.5, 0.1], [0.0, 2.0, 1.0]])
    np.testing.assert_allclose(best_component(success, True), [0.9, 1.0])
    np.testing.assert_allclose(best_component(distance, False), [0.1, 0.0])
    np.testing.assert_allclose(sorted_components(success, True), [0.95, 0.35, 0.05])
    np.testing.assert_allclose(sorted_components(distance, False), [0.05, 0.65, 1.25])


def straight_paths(offsets):
    t = np.linspace(0, 1, 10)
    return np.stack([np.stack([t, np.full_like(t, y)], -1) for y in offsets])  # [K, T, 2]


def test_count_distinct_exact_search():
    # Paths at heights 0, 0.6, 1.2, 2.4 with threshold 1: {0, 1.2, 2.4} is the largest distinct set.
    paths = straight_paths([0.0, 0.6, 1.2, 2.4])
    assert count_distinct(np.ones(4), paths, threshold=1.0) == 3
    # Greedy in index order would take 0.5 and 2.4 only; the exact search finds {0, 1.2, 2.4}.
    paths = straight_paths([0.5, 0.0, 1.2, 2.4, 1.6])
    assert count_distinct(np.ones(5), paths, threshold=1.0) == 3
    # Unsuccessful components do not count.
    assert count_distinct(np.array([1.0, 0.4, 0.0, 1.0, 0.0]), paths, threshold=1.0) == 2
    assert count_distinct(np.zeros(5), paths, threshold=1.0) == 0
    assert count_distinct(np.array([0.0, 0.6, 0, 0, 0]), paths, threshold=1.0) == 1


def test_count_distinct_takes_success_of_exactly_one_half_and_the_mean_distance_over_steps():
    assert count_distinct(np.array([0.5, 0.5]), straight_paths([0.0, 2.0]), threshold=1.0) == 2
    # Two paths that coincide except for a jump of 5 at one of 10 steps: a mean distance of 0.5 (their
    # largest one is 5), so with threshold 1 they are one solution.
    paths = straight_paths([0.0, 0.0])
    paths[1, 4, 1] = 5.0
    assert count_distinct(np.ones(2), paths, threshold=1.0) == 1
    assert count_distinct(np.ones(2), paths, threshold=0.4) == 2


def test_evaluate_splits_scores_the_train_contexts_first_then_the_test_contexts():
    """Three train contexts whose single component replays a demonstration, two test contexts whose
    component is far off: train success 1, test success 0, each split its own contexts."""
    task = get_task("planar-reacher")
    contexts = task.sample_contexts(5, np.random.default_rng(3))
    demos = task_spec(task.name).expert(task, contexts[:3], 1, np.random.default_rng(4))
    means = torch.cat([torch.as_tensor(demos.weights), torch.full((2, 1, 25), 5.0, dtype=torch.float64)])
    chols = 1e-4 * torch.eye(25, dtype=torch.float64).expand(5, 1, 25, 25).clone()
    data = SimpleNamespace(contexts=contexts, train_contexts=contexts[:3], test_contexts=contexts[3:])
    row, splits = evaluate_splits(task, GaussianMixtures(means, chols), data, 4, seed=0, iteration=0)
    assert row["train/success_rate"] == 1.0 and row["test/success_rate"] == 0.0
    assert splits["train"].component_metrics["success_rate"].shape == (3, 1)
    assert splits["test"].component_metrics["success_rate"].shape == (2, 1)


def test_distinct_solutions_averages_contexts():
    paths = np.stack([straight_paths([0.0, 2.0]), straight_paths([0.0, 0.5])])
    assert distinct_solutions(np.ones((2, 2)), paths, threshold=1.0) == 1.5


def test_policy_evaluation_of_expert_like_components():
    """Components centred on expert demonstrations succeed; their summary reflects it."""
    task = get_task("planar-reacher")
    contexts = task.sample_contexts(2, np.random.default_rng(0))
    demos = task_spec(task.name).expert(task, contexts, 3, np.random.default_rng(1))
    means = torch.as_tensor(demos.weights)  # [2, 3, 25]: one component per demonstration
    chols = 1e-3 * torch.eye(25, dtype=torch.float64).expand(2, 3, 25, 25).clone()
    evaluation = evaluate_policies(
        task, GaussianMixtures(means, chols), contexts, 20, torch.Generator().manual_seed(0)
    )
    assert evaluation.component_metrics["success_rate"].shape == (2, 3)
    assert evaluation.sample_paths.shape == (2, 3, 20, 30, 2)
    summary = split_summary(task, evaluation)
    assert summary["success_rate"] == 1.0
    assert summary["success_rate_per_component"] == [1.0, 1.0, 1.0]
    assert summary["distinct_solutions"] == 3.0
    expert = evaluate_expert(task, task.promp.rollout(demos.weights), contexts)
    assert expert["success_rate"] == 1.0 and expert["distinct_solutions"] == 3.0


def test_component_means_are_the_rollouts_of_the_means_and_the_limit_of_tight_samples():
    task = get_task("planar-reacher")
    generator = torch.Generator().manual_seed(0)
    D = task.promp.num_params
    policies = GaussianMixtures.initial(3, 2, D, 1.0, 1.0, generator)
    contexts = task.sample_contexts(3, np.random.default_rng(0))
    means = evaluate_component_means(task, policies, contexts)
    trajectories = task.trajectories(policies.means.reshape(-1, D))
    direct = task.metrics(trajectories, torch.as_tensor(contexts).repeat_interleave(2, dim=0))
    for name, values in direct.items():
        np.testing.assert_array_equal(means.component_metrics[name], values.reshape(3, 2).numpy())
    assert means.mean_paths.shape == (3, 2, task.num_steps, 2) and means.sample_paths.shape[2] == 1
    # samples from (nearly) zero covariance are the means: the sampled evaluation agrees
    tight = GaussianMixtures(policies.means, policies.chols * 1e-12)
    sampled = evaluate_policies(task, tight, contexts, 4, generator)
    for name, values in means.component_metrics.items():
        np.testing.assert_allclose(sampled.component_metrics[name], values, atol=1e-9)
