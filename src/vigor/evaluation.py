"""Evaluation of mixture policies and of expert demonstrations.

Per component, draw the task's number of evaluation samples, roll them out and average each metric; the
"best component" is chosen per metric and per context (the largest value for the task's
``higher_is_better`` metrics such as the success rate, the smallest for distances and penalties), then
averaged over contexts, which is what the paper reports. Versatility (``distinct_solutions``, ours) counts per
context the largest set of components that succeed at least half the time and whose mean end-effector
paths differ pairwise by more than the task's threshold.

Shapes: ``C`` contexts, ``K`` components, ``S`` samples, ``T`` steps, ``P`` end-effector coordinates.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import torch

from vigor.demos.split import ExperimentData
from vigor.policy.gmm import GaussianMixtures
from vigor.tasks.base import Task


@dataclass
class PolicyEvaluation:
    """Evaluation of ``C`` mixtures.

    Attributes:
        component_metrics: metric name -> ``[C, K]`` mean over each component's samples.
        mean_paths: ``[C, K, T, P]`` mean end-effector path of each component's samples.
        sample_paths: ``[C, K, S, T, P]`` the samples' end-effector paths (for plots).
        variants: the same policies evaluated another way, by suffix: the state-action methods report
            their mean-action and their sampled-action episodes side by side (``sampled``,
            ``mean_action``), the trajectory BC methods each component's mean weights beside its
            samples (``mean_weights``); ``summary.json`` and ``metrics.csv`` hold each variant's entries
            with the suffix (``success_rate_sampled``, ...).
    """

    component_metrics: dict[str, np.ndarray]
    mean_paths: np.ndarray
    sample_paths: np.ndarray
    variants: dict[str, PolicyEvaluation] = field(default_factory=dict)


def evaluate_policies(
    task: Task, policies: GaussianMixtures, contexts: np.ndarray, num_samples: int, generator: torch.Generator
) -> PolicyEvaluation:
    """Roll out ``num_samples`` samples of every component of every context's mixture.

    Args:
        policies: ``C`` mixtures; contexts: ``[C, c]``.
    """
    C, K, D = policies.means.shape
    samples = policies.sample_per_component(num_samples, generator).reshape(-1, D)
    repeated = torch.as_tensor(contexts, dtype=torch.float64).repeat_interleave(K * num_samples, dim=0)
    trajectories = task.trajectories(samples)
    metrics = task.metrics(trajectories, repeated)
    component_metrics = {k: v.reshape(C, K, num_samples).mean(-1).numpy() for k, v in metrics.items()}
    paths = task.end_effector_path(trajectories).reshape(C, K, num_samples, task.num_steps, -1).numpy()
    return PolicyEvaluation(component_metrics, paths.mean(axis=2), paths)


def evaluate_component_means(
    task: Task, policies: GaussianMixtures, contexts: np.ndarray
) -> PolicyEvaluation:
    """Roll out every component's mean (one deterministic movement per component): ``component_metrics``
    are that rollout's metrics, ``mean_paths`` its path and ``sample_paths`` ``[C, K, 1, T, P]`` the same.

    Args:
        policies: ``C`` mixtures; contexts: ``[C, c]``.
    """
    C, K, D = policies.means.shape
    trajectories = task.trajectories(policies.means.reshape(-1, D))
    repeated = torch.as_tensor(contexts, dtype=torch.float64).repeat_interleave(K, dim=0)
    metrics = task.metrics(trajectories, repeated)
    component_metrics = {k: v.reshape(C, K).numpy() for k, v in metrics.items()}
    paths = task.end_effector_path(trajectories).reshape(C, K, task.num_steps, -1).numpy()
    return PolicyEvaluation(component_metrics, paths, paths[:, :, None])


def evaluation_bytes(task: Task, num_contexts: int, num_components: int, num_samples: int) -> int:
    """Estimated working memory of :func:`evaluate_splits`: every context's ``num_components`` components
    with ``num_samples`` samples each, evaluated at once (``evaluation.samples_per_component=100000`` of the
    Planar Reacher's 12 contexts and 5 components are 6 M samples, about 34 GB)."""
    return num_contexts * num_components * num_samples * task.evaluation_bytes_per_sample()


def best_component(values: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """Per context, the best component's value, ``[C]`` from ``[C, K]``."""
    return values.max(axis=1) if higher_is_better else values.min(axis=1)


def sorted_components(values: np.ndarray, higher_is_better: bool) -> np.ndarray:
    """Each context's components sorted best first, averaged over contexts: ``[K]``."""
    ordered = np.sort(values, axis=1)
    if higher_is_better:
        ordered = ordered[:, ::-1]
    return ordered.mean(axis=0)


def count_distinct(success: np.ndarray, paths: np.ndarray, threshold: float, min_success: float = 0.5) -> int:
    """Size of the largest set of solutions with success >= ``min_success`` whose paths differ pairwise by
    more than ``threshold`` (mean point-wise Euclidean distance). Exact search over subsets.

    Args:
        success: ``[K]`` success rates; paths: ``[K, T, P]``.
    """
    candidates = np.flatnonzero(success >= min_success)
    if candidates.size <= 1:
        return int(candidates.size)
    chosen = paths[candidates]
    distance = np.linalg.norm(chosen[:, None] - chosen[None, :], axis=-1).mean(-1)  # [n, n]
    distinct = distance > threshold
    if candidates.size > 16:  # exact search is exponential; greedy is a lower bound
        selected: list[int] = []
        for i in range(candidates.size):
            if all(distinct[i, j] for j in selected):
                selected.append(i)
        return len(selected)
    for size in range(candidates.size, 1, -1):
        for subset in itertools.combinations(range(candidates.size), size):
            if all(distinct[i, j] for i, j in itertools.combinations(subset, 2)):
                return size
    return 1


def distinct_solutions(success: np.ndarray, paths: np.ndarray, threshold: float) -> float:
    """Mean over contexts of :func:`count_distinct`; success ``[C, K]``, paths ``[C, K, T, P]``."""
    return float(np.mean([count_distinct(s, p, threshold) for s, p in zip(success, paths, strict=True)]))


def split_summary(task: Task, evaluation: PolicyEvaluation) -> dict[str, object]:
    """The ``summary.json`` entry of one split: every metric of the best component (per metric and
    context, averaged over contexts), the sorted per-component success rates and the versatility."""
    metrics = evaluation.component_metrics
    summary: dict[str, object] = {
        name: float(best_component(values, name in task.higher_is_better).mean())
        for name, values in metrics.items()
    }
    summary["success_rate_per_component"] = sorted_components(metrics["success_rate"], True).tolist()
    summary["distinct_solutions"] = distinct_solutions(
        metrics["success_rate"], evaluation.mean_paths, task.versatility_threshold
    )
    for suffix, variant in evaluation.variants.items():
        summary.update({f"{key}_{suffix}": value for key, value in split_summary(task, variant).items()})
    return summary


def split_row(split: str, task: Task, evaluation: PolicyEvaluation) -> dict[str, float]:
    """Columns of one ``metrics.csv`` row for a split: best-component metrics and versatility."""
    summary = split_summary(task, evaluation)
    return {f"{split}/{k}": float(v) for k, v in summary.items() if not isinstance(v, list)}


def evaluate_expert(task: Task, trajectories: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
    """Metrics of expert demonstrations, each demonstration treated as one solution.

    Args:
        trajectories: ``[C, N, T, dof]``; contexts: ``[C, c]``.

    Returns:
        Means over all demonstrations of every metric, plus ``distinct_solutions`` (per context, the number
        of successful demonstrations with pairwise distinct paths, averaged).
    """
    C, N = trajectories.shape[:2]
    flat = torch.as_tensor(trajectories.reshape(C * N, *trajectories.shape[2:]), dtype=torch.float64)
    repeated = torch.as_tensor(contexts, dtype=torch.float64).repeat_interleave(N, dim=0)
    metrics = {k: v.reshape(C, N).numpy() for k, v in task.metrics(flat, repeated).items()}
    paths = task.end_effector_path(flat).reshape(C, N, task.num_steps, -1).numpy()
    result = {k: float(v.mean()) for k, v in metrics.items()}
    result["distinct_solutions"] = distinct_solutions(
        metrics["success_rate"], paths, task.versatility_threshold
    )
    return result


def evaluation_generator(seed: int, iteration: int) -> torch.Generator:
    """A generator for the evaluation of one iteration, independent of how often evaluation runs (so the
    evaluation schedule never changes the training)."""
    state = np.random.SeedSequence([seed, iteration, 0xE7A1]).generate_state(1)[0]
    return torch.Generator().manual_seed(int(state))


def evaluate_splits(
    task: Task,
    policies: GaussianMixtures,
    data: ExperimentData,
    num_samples: int,
    seed: int,
    iteration: int,
    component_means: bool = False,
) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
    """Evaluate the train and test policies (``policies`` holds the train contexts first, then the test
    ones) with ``num_samples`` samples per component, drawn from the generator of ``(seed, iteration)``;
    with ``component_means`` also every component's mean, as the ``mean_weights`` variant.

    Returns:
        The ``metrics.csv`` columns (``train/...``, ``test/...``) and the evaluation of each split.
    """
    evaluation = evaluate_policies(
        task, policies, data.contexts, num_samples, evaluation_generator(seed, iteration)
    )
    means = evaluate_component_means(task, policies, data.contexts) if component_means else None
    Ct = len(data.train_contexts)
    row: dict[str, float] = {}
    splits = {}
    for split, part in (("train", slice(0, Ct)), ("test", slice(Ct, None))):
        splits[split] = _part(evaluation, part)
        if means is not None:
            splits[split].variants["mean_weights"] = _part(means, part)
        row.update(split_row(split, task, splits[split]))
    return row, splits


def _part(evaluation: PolicyEvaluation, contexts: slice) -> PolicyEvaluation:
    """The evaluation of some of the contexts (without variants)."""
    return PolicyEvaluation(
        {k: v[contexts] for k, v in evaluation.component_metrics.items()},
        evaluation.mean_paths[contexts],
        evaluation.sample_paths[contexts],
    )
