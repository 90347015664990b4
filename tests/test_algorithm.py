"""Algorithm 1's pieces against oracles computed here: every policy sample is rolled out in its own
context (for the discriminators and for the policy step), and the policy step climbs the discriminators'
logits. Stand-in discriminators make each check exact and fast; the real ensembles have their own tests."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vigor.methods.policy_search import component_rollouts
from vigor.methods.vigor import VigorState, vigor_iteration
from vigor.policy.gmm import GaussianMixtures
from vigor.runtime import PhaseTimer
from vigor.settings import resolve_config
from vigor.tasks import get_task

TASK = get_task("planar-reacher")
D = TASK.promp.num_params


def _contexts(n: int, seed: int = 0) -> torch.Tensor:
    return torch.as_tensor(TASK.sample_contexts(n, np.random.default_rng(seed)))


def _policies(C: int, K: int, seed: int = 1) -> GaussianMixtures:
    return GaussianMixtures.initial(C, K, D, 1.0, 0.1, torch.Generator().manual_seed(seed))


def _alone(weights: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
    """The descriptors of ``weights [n, D]`` rolled out in ``context [c]``, one context at a time."""
    return TASK.rollout(weights.float(), context.float().expand(len(weights), -1))


def test_every_component_sample_is_rolled_out_in_its_own_context():
    C, K, S = 3, 2, 4
    contexts, policies = _contexts(C), _policies(C, K)
    samples, descriptors = component_rollouts(
        policies, S, torch.Generator().manual_seed(2), TASK, contexts, PhaseTimer()
    )
    descriptors = descriptors.reshape(C, K, S, *descriptors.shape[1:])
    for c in range(C):
        for k in range(K):
            torch.testing.assert_close(descriptors[c, k], _alone(samples[c, k], contexts[c]))


class _Stop(Exception):
    pass


class _Recorder:
    """Stands in for the ensemble: keeps what it was asked to fit on, then stops the iteration."""

    def fit(self, expert: torch.Tensor, learner: torch.Tensor) -> dict:
        self.learner = learner
        raise _Stop


def test_the_discriminators_see_each_fresh_sample_rolled_out_in_its_own_context():
    """Lines 4-9: ``n`` samples per context for each of the ``E`` discriminators; member ``e``'s learner
    block ``c`` holds its samples of context ``c``, rolled out there."""
    C, K, E, experts = 3, 2, 2, 7
    n = -(-experts // C)
    contexts, policies = _contexts(C), _policies(C, K)
    generator = torch.Generator().manual_seed(3)
    replay = torch.Generator().set_state(generator.get_state())
    config = resolve_config("planar-reacher", "vigor", overrides=[f"discriminator.num_discriminators={E}"])
    recorder = _Recorder()
    state = VigorState(policies, recorder, generator)
    expert = torch.zeros(experts, TASK.num_steps, 4)
    with pytest.raises(_Stop):
        vigor_iteration(state, TASK, expert, contexts, config, PhaseTimer())
    weights = policies.sample(E * n, replay).reshape(C, E, n, D)  # the draws the iteration made
    assert recorder.learner.shape[:2] == (E, C * n)
    for e in range(E):
        for c in range(C):
            torch.testing.assert_close(
                recorder.learner[e, c * n : (c + 1) * n], _alone(weights[c, e], contexts[c])
            )


class _CloseToTarget:
    """A fixed discriminator whose logit is minus the squared distance to one descriptor series."""

    def __init__(self, target: torch.Tensor) -> None:
        self.target = target

    def fit(self, expert: torch.Tensor, learner: torch.Tensor) -> dict:
        return {}

    def reward(self, descriptors: torch.Tensor) -> torch.Tensor:
        return -((descriptors.double() - self.target) ** 2).sum(dim=(1, 2))


def test_the_policy_step_climbs_the_discriminators_logits():
    """Lines 14-18 with a fixed discriminator: after a few KL-bounded steps the components' fresh samples
    score higher under it (scored here, with the right contexts), and every step stayed within the bound."""
    C, K = 2, 2
    contexts = _contexts(C, seed=4)
    policies = _policies(C, K, seed=5)
    target = _alone(torch.zeros(1, D, dtype=torch.float64), contexts[0])[0].double()
    discriminator = _CloseToTarget(target)
    config = resolve_config("planar-reacher", "vigor", overrides=["policy.samples_per_component=352"])

    def score(mixtures: GaussianMixtures) -> float:
        samples = mixtures.sample_per_component(200, torch.Generator().manual_seed(6))
        return float(
            torch.stack(
                [discriminator.reward(_alone(samples[c].reshape(-1, D), contexts[c])) for c in range(C)]
            ).mean()
        )

    state = VigorState(policies, discriminator, torch.Generator().manual_seed(7))
    before = score(state.policies)
    for _ in range(4):
        metrics = vigor_iteration(state, TASK, target[None], contexts, config, PhaseTimer())
        assert metrics["policy/max_kl"] <= config.policy.kl_bound * (1 + 1e-6)
        assert metrics["policy/failed_duals"] == 0 and metrics["policy/failed_surrogates"] == 0
    assert score(state.policies) > before + 0.1 * abs(before)
