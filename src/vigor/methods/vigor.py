"""VIGOR (Freymuth et al., CoRL 2022), Algorithm 1, batched over contexts, components and samples.

Read :func:`vigor_iteration` next to the paper's Algorithm 1: it is the loop body (lines 4-18). The math
lives in small named pieces beside it: the mixtures in :mod:`vigor.policy.gmm`, the surrogate fit and the
KL-bounded MORE step in :mod:`vigor.policy.more`, the discriminator ensemble in :mod:`vigor.discriminator`.
:func:`train_vigor` is the driver around it: initial policies and discriminators, then the loop of
checkpoints, evaluations and run-directory rows that EM+D-REX shares
(:func:`~vigor.methods.common.run_policy_iterations`).

Shapes: ``C`` contexts (train first, then test), ``K`` components, ``S`` samples per component, ``D``
ProMP parameters, ``E`` discriminators, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from vigor.config import Config
from vigor.discriminator import DiscriminatorEnsemble
from vigor.methods.common import (
    ExperimentData,
    PhaseTimer,
    ProgressCallback,
    expert_descriptors,
    run_policy_iterations,
    seed_everything,
    write_results,
)
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import update_components
from vigor.runs import RunDirectory
from vigor.tasks.base import Task


@dataclass
class VigorState:
    """Everything a VIGOR run carries from one iteration to the next (and into a checkpoint)."""

    iteration: int  #: completed iterations
    policies: GaussianMixtures  #: one mixture per context, train contexts first
    discriminators: DiscriminatorEnsemble  #: warm-started every iteration
    generator: torch.Generator  #: policy samples
    elapsed_s: float = 0.0


def vigor_iteration(
    state: VigorState,
    task: Task,
    expert: torch.Tensor,
    contexts: torch.Tensor,
    config: Config,
    timer: PhaseTimer,
) -> dict[str, float]:
    """One iteration of Algorithm 1 for all contexts at once.

    Args:
        expert: ``[Ne, T, F]`` the expert descriptors O^(p) of the train contexts.
        contexts: ``[C, c]`` train and test contexts, in the order of ``state.policies``.

    Returns:
        Metrics of the discriminator training and the policy update.
    """
    policies, generator = state.policies, state.generator
    C, K, D = policies.means.shape
    E = config.discriminator.num_discriminators
    contexts32 = contexts.float()

    # Lines 1, 4-9: n = |O^(p)| / |c| fresh samples per context, drawn anew for every discriminator.
    with timer("sampling_rollout"):
        n = math.ceil(expert.shape[0] / C)
        weights = policies.sample(E * n, generator).reshape(C, E, n, D).transpose(0, 1).reshape(-1, D)
        # Rollouts for the discriminators run in float32, the networks' precision.
        learner = task.rollout(weights.float(), contexts32.repeat(E, 1).repeat_interleave(n, dim=0))
        learner = learner.reshape(E, C * n, *learner.shape[1:])

    # Lines 11-12: train the discriminators phi(O) with the stepwise BCE against the experts.
    with timer("discriminator_training"):
        metrics = {f"discriminator/{k}": v for k, v in state.discriminators.fit(expert, learner).items()}

    # Lines 14-18: per context and component, maximise E_q[phi(O(w))] - KL(q || q_old) with KL <= eps.
    # phi estimates log p*(O) - log q_old(O), so it is the whole reward (no -log q term: spec 2.4).
    with timer("sampling_rollout"):
        samples = policies.sample_per_component(config.policy.samples_per_component, generator)  # [C,K,S,D]
        S = samples.shape[2]
        descriptors = task.rollout(samples.reshape(-1, D).float(), contexts32.repeat_interleave(K * S, dim=0))
    with timer("reward"):
        rewards = state.discriminators.reward(descriptors).reshape(C * K, S)
    state.policies, policy_metrics = update_components(
        policies, samples, rewards, config.policy.kl_bound, timer
    )
    metrics.update(
        {
            "reward/mean": float(rewards.mean()),
            "reward/std": float(rewards.std(dim=1).mean()),
            **policy_metrics,
        }
    )
    return metrics


def _checkpoint(state: VigorState) -> dict:
    return {
        "iteration": state.iteration,
        "policies": state.policies.state_dict(),
        "discriminators": state.discriminators.state_dict(),
        "generator": state.generator.get_state(),
        "torch_rng": torch.get_rng_state(),
        "elapsed_s": state.elapsed_s,
    }


def _restore(state: VigorState, checkpoint: dict) -> None:
    state.iteration = checkpoint["iteration"]
    state.policies = GaussianMixtures.from_state_dict(checkpoint["policies"])
    state.discriminators.load_state_dict(checkpoint["discriminators"])
    state.generator.set_state(checkpoint["generator"])
    torch.set_rng_state(checkpoint["torch_rng"])
    state.elapsed_s = checkpoint["elapsed_s"]


def train_vigor(
    config: Config,
    task: Task,
    data: ExperimentData,
    run: RunDirectory,
    resume: bool = False,
    progress: ProgressCallback | None = None,
) -> dict[str, object]:
    """Run VIGOR for ``config.iterations`` iterations, writing the run directory; return the summary."""
    generator = seed_everything(config.seed)
    contexts = torch.as_tensor(data.contexts, dtype=torch.float64)
    expert = expert_descriptors(task, data)
    policies = GaussianMixtures.initial(
        len(contexts),
        config.policy.num_components,
        task.promp.num_params,
        config.policy.init_mean_std,
        config.policy.init_covariance,
        generator,
    )
    discriminators = DiscriminatorEnsemble(
        config.discriminator, expert.shape[-1], task.num_steps, config.seed
    )
    state = VigorState(0, policies, discriminators, generator)
    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None:
        _restore(state, checkpoint)

    def update(timer: PhaseTimer) -> dict[str, float]:
        return vigor_iteration(state, task, expert, contexts, config, timer)

    splits = run_policy_iterations(
        config, task, data, run, state, update, lambda: _checkpoint(state), progress
    )
    return write_results(run, config, task, data, splits, state.elapsed_s)


def final_policies(run: RunDirectory) -> GaussianMixtures:
    """The policies stored in a run's last checkpoint."""
    checkpoint = run.load_checkpoint()
    if checkpoint is None:
        raise FileNotFoundError(run.checkpoints)
    return GaussianMixtures.from_state_dict(checkpoint["policies"])
