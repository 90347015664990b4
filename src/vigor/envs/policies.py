"""Stable-Baselines3 policies of the state-action baselines: a mixture-density policy for BC-GMM(S), and
the per-component Gaussians of any of them for component-wise closed-loop evaluation.

:class:`MixturePolicy` is an ``ActorCriticPolicy`` (so imitation's ``bc.BC`` trains it like any SB3
policy) whose action head gives ``K`` diagonal Gaussians: per-component linear means on the shared latent,
a state-independent log-std ``[K, A]`` (initialised at 0), and either context-dependent mixture logits from
a linear head (``train_weights``) or uniform weights. The entropy imitation's BC regularises with is the
"independent_gaussian" approximation ``sum_k w_k H(N_k) + H(w)`` (the exact mixture entropy has no closed
form). Shapes: ``N`` observations, ``K`` components, ``A`` action entries.
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

D_ = torch.distributions


class MixtureDistribution(Distribution):
    """A mixture of ``K`` diagonal Gaussians over actions (SB3's ``Distribution`` interface)."""

    def __init__(self) -> None:
        super().__init__()
        self.gaussians: D_.Independent | None = None
        self.categorical: D_.Categorical | None = None

    def proba_distribution_net(self, *args: Any, **kwargs: Any) -> nn.Module:
        raise NotImplementedError("MixturePolicy builds its own head")

    def proba_distribution(
        self, means: torch.Tensor, log_std: torch.Tensor, logits: torch.Tensor
    ) -> MixtureDistribution:
        """``means [N, K, A]``, ``log_std [K, A]``, ``logits [N, K]``."""
        self.gaussians = D_.Independent(
            D_.Normal(means, log_std.exp().expand_as(means)), 1, validate_args=False
        )
        self.categorical = D_.Categorical(logits=logits, validate_args=False)
        self.distribution = D_.MixtureSameFamily(self.categorical, self.gaussians, validate_args=False)
        return self

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """``[N]`` from ``actions [N, A]``."""
        return self.distribution.log_prob(actions)

    def entropy(self) -> torch.Tensor:
        """``[N]``: ``sum_k w_k H(N_k) + H(w)``."""
        return (self.categorical.probs * self.gaussians.entropy()).sum(-1) + self.categorical.entropy()

    def sample(self) -> torch.Tensor:
        return self.distribution.sample()

    def mode(self) -> torch.Tensor:
        """The mean of each observation's most likely component, ``[N, A]``."""
        means = self.gaussians.mean
        best = self.categorical.probs.argmax(-1)
        return means[torch.arange(len(means)), best]

    def actions_from_params(
        self, means: torch.Tensor, log_std: torch.Tensor, logits: torch.Tensor, deterministic: bool = False
    ) -> torch.Tensor:
        self.proba_distribution(means, log_std, logits)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(
        self, means: torch.Tensor, log_std: torch.Tensor, logits: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.actions_from_params(means, log_std, logits)
        return actions, self.log_prob(actions)


class MixturePolicy(ActorCriticPolicy):
    """An SB3 actor-critic policy with a ``num_components`` mixture-density action head (module docstring);
    the other arguments are ``ActorCriticPolicy``'s (the value head is built but unused by BC)."""

    def __init__(
        self, *args: Any, num_components: int = 5, train_weights: bool = True, **kwargs: Any
    ) -> None:
        self.num_components = num_components
        self.train_weights = train_weights
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        K, A = self.num_components, self.action_space.shape[0]
        latent = self.mlp_extractor.latent_dim_pi
        self.action_net = nn.Linear(latent, K * A + (K if self.train_weights else 0))
        self.log_std = nn.Parameter(torch.full((K, A), float(self.log_std_init)))
        if self.ortho_init:
            self.init_weights(self.action_net, gain=0.01)  # near-equal means and weights at the start
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _head(self, latent_pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        K, A = self.num_components, self.action_space.shape[0]
        out = self.action_net(latent_pi)
        means = out[:, : K * A].reshape(-1, K, A)
        logits = out[:, K * A :] if self.train_weights else torch.zeros(len(out), K)
        return means, logits

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> MixtureDistribution:
        means, logits = self._head(latent_pi)
        return MixtureDistribution().proba_distribution(means, self.log_std, logits)

    def components(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``means [N, K, A]``, ``stds [N, K, A]`` and ``weights [N, K]`` at observations ``[N, F]``."""
        latent_pi = self.mlp_extractor.forward_actor(self.extract_features(obs))
        means, logits = self._head(latent_pi)
        return means, self.log_std.exp().expand_as(means), logits.softmax(-1)


def component_gaussians(policy: ActorCriticPolicy, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each component's action Gaussian at observations ``obs [N, F]``: ``means [N, K, A]``, ``stds [N, K,
    A]`` (``K = 1`` for SB3's diagonal-Gaussian policies)."""
    if isinstance(policy, MixturePolicy):
        means, stds, _ = policy.components(obs)
        return means, stds
    distribution = policy.get_distribution(obs).distribution
    if not isinstance(distribution, D_.Normal):
        raise TypeError(
            f"component-wise evaluation needs Gaussian actions, not {type(distribution).__name__}"
        )
    return distribution.mean[:, None], distribution.stddev[:, None]
