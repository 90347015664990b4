"""What the policy-search methods (VIGOR, EM+D-REX) share: the initial mixtures, and the step that samples
every component, scores the samples with the method's own reward and moves every component by a
KL-bounded MORE step (:func:`improve_components`).

Shapes: ``C`` contexts (train first, then test), ``K`` components, ``S`` samples per component, ``D`` ProMP
parameters, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from vigor.config import Config
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import update_components
from vigor.runtime import PhaseTimer
from vigor.tasks.base import Task


def initial_policies(
    config: Config, task: Task, num_contexts: int, generator: torch.Generator
) -> GaussianMixtures:
    """The initial mixtures of every context: means ~ N(0, init_mean_std^2 I), covariances
    init_covariance * I (the same for every policy-search method, from the same seed)."""
    policy = config.policy
    return GaussianMixtures.initial(
        num_contexts, policy.num_components, task.promp.num_params, policy.init_mean_std,
        policy.init_covariance, generator,
    )  # fmt: skip


def component_rollouts(
    policies: GaussianMixtures,
    num_samples: int,
    generator: torch.Generator,
    task: Task,
    contexts: torch.Tensor,
    timer: PhaseTimer,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fresh samples of every component and their descriptors.

    Args:
        contexts: ``[C, c]`` in the order of ``policies``.

    Returns:
        ``samples [C, K, S, D]`` (float64) and ``descriptors [C * K * S, T, F]``, rolled out in float32, the
        networks' precision.
    """
    C, K, D = policies.means.shape
    with timer("sampling_rollout"):
        samples = policies.sample_per_component(num_samples, generator)
        repeated = contexts.float().repeat_interleave(K * samples.shape[2], dim=0)
        descriptors = task.rollout(samples.reshape(-1, D).float(), repeated)
    return samples, descriptors


#: ``score(samples [C, K, S, D], descriptors [C * K * S, T, F]) -> (rewards [C * K, S], metrics)``: a
#: method's reward of fresh component samples, with the metrics it reports besides their mean and spread.
ComponentScore = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, dict[str, float]]]


def improve_components(
    policies: GaussianMixtures,
    score: ComponentScore,
    generator: torch.Generator,
    task: Task,
    contexts: torch.Tensor,
    config: Config,
    timer: PhaseTimer,
) -> tuple[GaussianMixtures, dict[str, float]]:
    """One policy-search step of every component of every context: ``S`` fresh samples per component
    rolled out, scored by ``score``, then the KL-bounded VIPS/MORE update (``policy.kl_bound``).

    Args:
        contexts: ``[C, c]`` in the order of ``policies``.

    Returns:
        The updated mixtures and the step's metrics: ``reward/mean``, ``reward/std`` (the mean over
        components of the rewards' spread), the score's own, then the update's (``policy/...``).
    """
    S = config.policy.samples_per_component
    samples, descriptors = component_rollouts(policies, S, generator, task, contexts, timer)  # [C,K,S,D]
    rewards, score_metrics = score(samples, descriptors)
    updated, policy_metrics = update_components(policies, samples, rewards, config.policy.kl_bound, timer)
    return updated, {
        "reward/mean": float(rewards.mean()),
        "reward/std": float(rewards.std(dim=1).mean()),
        **score_metrics,
        **policy_metrics,
    }


def policy_update_bytes(config: Config, task: Task, num_contexts: int) -> int:
    """Estimated peak memory of one policy update of every component: the samples (float64), their
    descriptors (float32), the quadratic surrogate's features and normal equations (float32), with a
    factor 2 for the temporaries around them."""
    B, S, D = (
        num_contexts * config.policy.num_components,
        config.policy.samples_per_component,
        task.promp.num_params,
    )
    coefficients = D * (D + 3) // 2 + 1
    samples = B * S * D * 8
    descriptors = B * S * task.num_steps * task.num_features * 4
    surrogate = B * S * coefficients * 4 + B * coefficients * coefficients * 4
    return 2 * (samples + descriptors + surrogate)
