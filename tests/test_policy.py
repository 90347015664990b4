"""Property tests of the batched mixtures and the KL-bounded MORE step."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import (
    CONSTANT_REWARD,
    FAILED_SURROGATE,
    OK,
    QuadraticSurrogate,
    fit_quadratic_surrogate,
    more_step,
)


def random_spd(dim: int, generator: torch.Generator, scale: float = 1.0) -> torch.Tensor:
    a = torch.randn(dim, dim, generator=generator, dtype=torch.float64)
    return scale * (a @ a.T / dim + 0.1 * torch.eye(dim, dtype=torch.float64))


def random_components(batch: int, dim: int, generator: torch.Generator):
    means = 2 * torch.randn(batch, dim, generator=generator, dtype=torch.float64)
    covariances = torch.stack(
        [
            random_spd(dim, generator, scale=float(torch.rand(1, generator=generator)) * 3 + 0.1)
            for _ in range(batch)
        ]
    )
    return means, torch.linalg.cholesky(covariances)


def gaussian_kl(mean_new, cov_new, mean_old, cov_old) -> torch.Tensor:
    dim = mean_new.shape[-1]
    precision_old = torch.linalg.inv(cov_old)
    diff = mean_old - mean_new
    return 0.5 * (
        torch.logdet(cov_old)
        - torch.logdet(cov_new)
        - dim
        + torch.einsum("bij,bji->b", precision_old, cov_new)
        + torch.einsum("bi,bij,bj->b", diff, precision_old, diff)
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.integers(1, 12),
    kl_bound=st.sampled_from([0.01, 0.2, 1.0]),
    reward_scale=st.floats(1e-3, 1e3),
    concave=st.booleans(),
)
def test_more_step_respects_kl_bound_and_improves(seed, dim, kl_bound, reward_scale, concave):
    generator = torch.Generator().manual_seed(seed)
    batch = 4
    means, chols = random_components(batch, dim, generator)
    quadratic = torch.stack([random_spd(dim, generator) for _ in range(batch)]) * reward_scale
    if not concave:  # indefinite quadratic rewards must still give positive definite covariances
        quadratic = quadratic - 1.5 * reward_scale * torch.eye(dim, dtype=torch.float64)
    linear = reward_scale * torch.randn(batch, dim, generator=generator, dtype=torch.float64)
    surrogate = QuadraticSurrogate(
        quadratic, linear, torch.ones(batch, dtype=torch.bool), torch.zeros(batch, dtype=torch.bool)
    )
    step = more_step(means, chols, surrogate, kl_bound)
    assert (step.status == OK).all()
    new_cov = step.chol @ step.chol.transpose(-1, -2)
    old_cov = chols @ chols.transpose(-1, -2)
    assert (torch.linalg.eigvalsh(new_cov) > 0).all()
    kl = gaussian_kl(step.mean, new_cov, means, old_cov)
    assert (kl <= kl_bound + 1e-6).all()
    torch.testing.assert_close(kl, step.kl, atol=1e-6, rtol=1e-6)
    assert (step.kl <= kl_bound).all()  # the bisection returns its feasible end, never the other
    # The step maximises E[f] - (eta + 1) KL, so E[f] improves at least by the KL it spends.
    before = surrogate.expectation(means, old_cov)
    after = surrogate.expectation(step.mean, new_cov)
    assert (after - before >= kl - 1e-6 * (1 + before.abs())).all()
    # Where the bound is active, it is tight (the dual's root): the step uses the whole budget.
    active = step.eta > 1e-8
    assert (kl[active] >= kl_bound * (1 - 1e-4)).all()


def test_more_step_with_inactive_bound_is_the_vips_step():
    """A tiny reward cannot spend the KL budget; then eta = 0 and Q_new = Q_old + R."""
    generator = torch.Generator().manual_seed(1)
    means, chols = random_components(3, 4, generator)
    quadratic = 1e-3 * torch.stack([random_spd(4, generator) for _ in range(3)])
    linear = 1e-3 * torch.randn(3, 4, generator=generator, dtype=torch.float64)
    surrogate = QuadraticSurrogate(
        quadratic, linear, torch.ones(3, dtype=torch.bool), torch.zeros(3, dtype=torch.bool)
    )
    step = more_step(means, chols, surrogate, 0.2)
    assert torch.all(step.eta == 0)
    old_precision = torch.cholesky_inverse(chols)
    new_precision = torch.cholesky_inverse(step.chol)
    torch.testing.assert_close(new_precision, old_precision + quadratic)


def test_surrogate_recovers_an_exact_quadratic():
    generator = torch.Generator().manual_seed(2)
    batch, dim, samples = 3, 6, 200
    means, chols = random_components(batch, dim, generator)
    quadratic = torch.stack([random_spd(dim, generator) for _ in range(batch)])
    linear = torch.randn(batch, dim, generator=generator, dtype=torch.float64)
    x = means[:, None] + torch.randn(batch, samples, dim, generator=generator, dtype=torch.float64) @ chols.mT
    rewards = (
        -0.5 * torch.einsum("bsi,bij,bsj->bs", x, quadratic, x) + torch.einsum("bsi,bi->bs", x, linear) + 7.0
    )
    surrogate = fit_quadratic_surrogate(x, rewards, means, chols)
    assert surrogate.ok.all()
    # float32 normal equations (see fit_quadratic_surrogate): ~6 significant digits
    assert ((surrogate.quadratic - quadratic).norm() / quadratic.norm()) < 1e-4
    assert ((surrogate.linear - linear).norm() / linear.norm()) < 1e-4


def test_constant_rewards_leave_components_unchanged():
    generator = torch.Generator().manual_seed(3)
    means, chols = random_components(2, 3, generator)
    x = means[:, None] + torch.randn(2, 50, 3, generator=generator, dtype=torch.float64) @ chols.mT
    surrogate = fit_quadratic_surrogate(x, torch.ones(2, 50, dtype=torch.float64), means, chols)
    step = more_step(means, chols, surrogate, 0.2)
    assert (step.status == CONSTANT_REWARD).all()
    torch.testing.assert_close(step.mean, means)
    torch.testing.assert_close(step.chol, chols)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_rewards_are_reported_as_failed_not_applied(bad):
    """A NaN or infinite reward is a failed surrogate (counted in ``policy/failed_surrogates``), not a flat
    reward skipped as ``CONSTANT_REWARD``; the component stays as it was."""
    generator = torch.Generator().manual_seed(4)
    means, chols = random_components(2, 3, generator)
    x = means[:, None] + torch.randn(2, 50, 3, generator=generator, dtype=torch.float64) @ chols.mT
    rewards = torch.randn(2, 50, generator=generator, dtype=torch.float64)
    rewards[1, 5] = bad
    surrogate = fit_quadratic_surrogate(x, rewards, means, chols)
    assert surrogate.ok.tolist() == [True, False] and not surrogate.constant_reward.any()
    step = more_step(means, chols, surrogate, 0.2)
    assert step.status.tolist() == [OK, FAILED_SURROGATE]
    torch.testing.assert_close(step.mean[1], means[1])
    torch.testing.assert_close(step.chol[1], chols[1])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dim=st.integers(1, 5), components=st.integers(1, 4))
def test_mixture_log_density_matches_scipy(seed, dim, components):
    generator = torch.Generator().manual_seed(seed)
    mixtures = GaussianMixtures.initial(2, components, dim, 1.0, 1.0, generator)
    means, chols = random_components(2 * components, dim, generator)
    mixtures = GaussianMixtures(means.reshape(2, components, dim), chols.reshape(2, components, dim, dim))
    x = torch.randn(2, 7, dim, generator=generator, dtype=torch.float64) * 2
    ours = mixtures.log_prob(x).numpy()
    covariances = mixtures.covariances.numpy()
    for c in range(2):
        log_densities = np.stack(
            [
                multivariate_normal(mixtures.means[c, k].numpy(), covariances[c, k]).logpdf(x[c].numpy())
                for k in range(components)
            ]
        ).reshape(components, -1)
        expected = logsumexp(log_densities, axis=0) - np.log(components)
        np.testing.assert_allclose(ours[c], expected, rtol=1e-9, atol=1e-9)


def test_mixture_sampling_moments():
    generator = torch.Generator().manual_seed(5)
    means, chols = random_components(2, 3, generator)
    mixtures = GaussianMixtures(means.reshape(1, 2, 3), chols.reshape(1, 2, 3, 3))
    per_component = mixtures.sample_per_component(40000, generator)[0]
    for k in range(2):
        torch.testing.assert_close(per_component[k].mean(0), means[k], atol=0.06, rtol=0)
        torch.testing.assert_close(
            torch.cov(per_component[k].T), mixtures.covariances[0, k], atol=0.1, rtol=0.05
        )
    pooled = mixtures.sample(40000, generator)[0]
    torch.testing.assert_close(pooled.mean(0), means.mean(0), atol=0.08, rtol=0)
    # law of total covariance for two equally weighted components: the mean of their covariances plus the
    # covariance of their means
    centred = means - means.mean(0)
    total = mixtures.covariances[0].mean(0) + centred.T @ centred / 2
    torch.testing.assert_close(torch.cov(pooled.T), total, atol=0.15, rtol=0.05)
    entropy = mixtures.component_entropy()[0, 0]
    expected = 0.5 * torch.logdet(2 * math.pi * math.e * mixtures.covariances[0, 0])
    torch.testing.assert_close(entropy, expected)
