"""The bfloat16 reward pass leaves the policy update unaffected (what justifies ``reward_precision=auto``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from vigor.config import DiscriminatorConfig
from vigor.discriminator import DiscriminatorEnsemble
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import fit_quadratic_surrogate, more_step
from vigor.tasks import get_task


def gaussian_kl(mean_a, chol_a, mean_b, chol_b) -> torch.Tensor:
    """KL(a || b) per component."""
    dim = mean_a.shape[-1]
    cov_a = chol_a @ chol_a.mT
    precision_b = torch.cholesky_inverse(chol_b)
    diff = mean_b - mean_a
    log_det = lambda chol: 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)  # noqa: E731
    return 0.5 * (
        log_det(chol_b)
        - log_det(chol_a)
        - dim
        + torch.einsum("bij,bji->b", precision_b, cov_a)
        + torch.einsum("bi,bij,bj->b", diff, precision_b, diff)
    )


def test_bfloat16_rewards_give_the_same_more_step():
    torch.manual_seed(0)
    task = get_task("planar-reacher")
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(4, rng)
    demos = task.expert(contexts, 5, rng)
    expert = task.descriptors(demos.trajectories.reshape(-1, 30, 5), np.repeat(contexts, 5, 0)).float()
    generator = torch.Generator().manual_seed(0)
    policies = GaussianMixtures.initial(4, 5, 25, 1.0, 1.0, generator)
    config = DiscriminatorConfig(reward_precision="float32")
    ensemble = DiscriminatorEnsemble(config, 4, 30, seed=0)
    for _ in range(5):  # a few VIGOR-like fits so the networks are trained, not random
        learner = policies.sample(10, generator).reshape(-1, 25)
        descriptors = task.rollout(
            learner.float(), torch.as_tensor(contexts).float().repeat_interleave(10, 0)
        )
        ensemble.fit(expert, descriptors.reshape(1, 40, 30, 4).expand(5, -1, -1, -1).contiguous())

    samples = policies.sample_per_component(512, generator)  # [4, 5, 512, 25]
    repeated = torch.as_tensor(contexts).float().repeat_interleave(5 * 512, 0)
    descriptors = task.rollout(samples.reshape(-1, 25).float(), repeated)
    rewards32 = ensemble.reward(descriptors)
    ensemble.config = dataclasses.replace(config, reward_precision="bfloat16")
    rewards16 = ensemble.reward(descriptors)
    assert torch.corrcoef(torch.stack((rewards32, rewards16)))[0, 1] > 0.999

    means, chols = policies.means.reshape(20, 25), policies.chols.reshape(20, 25, 25)
    steps = [
        more_step(
            means,
            chols,
            fit_quadratic_surrogate(samples.reshape(20, 512, 25), r.reshape(20, 512), means, chols),
            0.2,
        )
        for r in (rewards32, rewards16)
    ]
    assert all((step.status == 0).all() for step in steps)
    # Both steps move each component by KL 0.2 from the old one; they land within a small fraction of that.
    kl_between = gaussian_kl(steps[1].mean, steps[1].chol, steps[0].mean, steps[0].chol)
    assert kl_between.max() < 1e-3, kl_between  # measured: 6e-6


@pytest.mark.parametrize("precision", ["float32", "bfloat16", "auto"])
def test_reward_precision_option(precision):
    ensemble = DiscriminatorEnsemble(DiscriminatorConfig(reward_precision=precision), 4, 30, seed=1)
    rewards = ensemble.reward(torch.randn(100, 30, 4))
    assert rewards.shape == (100,) and rewards.dtype == torch.float64 and torch.isfinite(rewards).all()
