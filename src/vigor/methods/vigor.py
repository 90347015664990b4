"""VIGOR (Freymuth et al., CoRL 2022), Algorithm 1, batched over contexts, components and samples.

Read :func:`vigor_iteration` next to the paper's Algorithm 1: it is the loop body (lines 4-18). The math
lives in small named pieces beside it: the mixtures in :mod:`vigor.policy.gmm`, the surrogate fit and the
KL-bounded MORE step in :mod:`vigor.policy.more` (the step of every component, shared with EM+D-REX, in
:func:`vigor.methods.policy_search.improve_components`), the discriminator ensemble in
:mod:`vigor.discriminator`.
:class:`Vigor` is the method around it: the initial policies and discriminators,
and the checkpointed state; the loop, evaluations and run-directory rows are the shared driver's
(:func:`vigor.methods.driver.train`).

Shapes: ``C`` contexts (train first, then test), ``K`` components, ``S`` samples per component, ``D``
ProMP parameters, ``E`` discriminators, ``T`` steps, ``F`` descriptor features.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from vigor.config import Config
from vigor.demos.split import expert_descriptors
from vigor.discriminator.training import DiscriminatorEnsemble
from vigor.evaluation import evaluation_bytes
from vigor.methods.driver import Method
from vigor.methods.policy_search import improve_components, initial_policies, policy_update_bytes
from vigor.policy.gmm import GaussianMixtures
from vigor.runtime import PhaseTimer, seed_everything
from vigor.tasks.base import Task


@dataclass
class VigorState:
    """What VIGOR carries from one iteration to the next (and into a checkpoint)."""

    policies: GaussianMixtures  #: one mixture per context, train contexts first
    discriminators: DiscriminatorEnsemble  #: warm-started every iteration
    generator: torch.Generator  #: policy samples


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
    # phi estimates log p*(O) - log q_old(O), so it is the whole reward: with the unit KL penalty of the
    # VIPS step, the -log q and responsibility terms cancel (docs/decisions.md).
    def discriminator_reward(samples: torch.Tensor, descriptors: torch.Tensor):
        with timer("reward"):
            return state.discriminators.reward(descriptors).reshape(C * K, -1), {}

    state.policies, policy_metrics = improve_components(
        policies, discriminator_reward, generator, task, contexts, config, timer
    )
    return {**metrics, **policy_metrics}


class Vigor(Method):
    """VIGOR: per context a Gaussian mixture over ProMP weights, moved every iteration by KL-bounded
    MORE steps towards higher logits of a discriminator ensemble retrained against the experts."""

    name = "vigor"

    def setup(self) -> None:
        config, task = self.config, self.task
        generator = seed_everything(config.seed)
        self.contexts = torch.as_tensor(self.data.contexts, dtype=torch.float64)
        self.expert = expert_descriptors(task, self.data)
        policies = initial_policies(config, task, len(self.contexts), generator)
        discriminators = DiscriminatorEnsemble(
            config.discriminator, self.expert.shape[-1], task.num_steps, config.seed
        )
        self.state = VigorState(policies, discriminators, generator)

    def memory_bytes(self) -> int:
        config, task = self.config, self.task
        expert = len(self.data.train_contexts) * self.data.expert_trajectories.shape[1]
        disc = config.discriminator
        learner = disc.num_discriminators * expert * task.num_steps * task.num_features * 4
        # the networks' activations over a chunk of samples ([members, chunk, channels, T] float32), one per
        # layer plus the input and output and the autograd copies: 5 tensors at 2 layers, measured
        # (benchmarks/memory_estimate.py)
        activations = disc.num_discriminators * disc.chunk_size * disc.channels * task.num_steps * 4
        # the reward pass holds one chunk per thread, of one member at a time (about 3 such tensors each)
        concurrent = 3 * torch.get_num_threads() * activations // disc.num_discriminators
        samples = config.evaluation.samples_per_component
        return (
            policy_update_bytes(config, task, len(self.data.contexts))
            + 2 * learner
            + max((disc.layers + 3) * activations, concurrent)
            + evaluation_bytes(task, len(self.data.contexts), config.policy.num_components, samples)
        )

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        return vigor_iteration(self.state, self.task, self.expert, self.contexts, self.config, timer)

    def policies(self) -> GaussianMixtures:
        return self.state.policies

    def state_dict(self) -> dict:
        return {
            "policies": self.state.policies.state_dict(),
            "discriminators": self.state.discriminators.state_dict(),
            "generator": self.state.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.state.policies = GaussianMixtures.from_state_dict(state["policies"])
        self.state.discriminators.load_state_dict(state["discriminators"])
        self.state.generator.set_state(state["generator"])
