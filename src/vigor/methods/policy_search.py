"""What the policy-search methods (VIGOR, EM+D-REX) share: the initial mixtures and the sampled rollouts of
every component that each method scores with its own reward before the MORE step.

Shapes: ``C`` contexts (train first, then test), ``K`` components, ``S`` samples per component, ``D`` ProMP
parameters, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

import torch

from vigor.config import Config
from vigor.policy.gmm import GaussianMixtures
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
