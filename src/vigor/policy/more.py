"""The VIPS/MORE update of Gaussian components, batched over ``B`` components (all contexts x components).

One step (Abdolmaleki et al. 2015; Arenz et al. 2020), for each component ``q_old = N(mu, Sigma)`` and
reward ``f`` evaluated on fresh samples of that component:

1. fit a quadratic surrogate ``f(x) ~ -0.5 x^T R x + r^T x + const`` by ridge regression on the samples
   (:func:`fit_quadratic_surrogate`);
2. maximise ``E_q[f] - KL(q || q_old)`` subject to ``KL(q || q_old) <= eps``. For a Gaussian ``q`` the
   maximiser of the Lagrangian with multiplier ``eta`` is ``Q = Q_old + R / (eta + 1)``,
   ``q = q_old + r / (eta + 1)`` in natural parameters (precision ``Q``, linear term ``q = Q mu``);
   the dual's gradient is ``eps - KL(eta)`` and ``KL`` falls monotonically with ``eta``, so the optimum is
   ``eta = 0`` when that step already satisfies the bound and otherwise the root of ``KL(eta) = eps``, found
   for all components at once by bisection on ``log(eta + 1)`` (:func:`more_step`).

The "+ 1" (``eta_offset`` 1) is the unit KL penalty of VIPS; it is why VIGOR's reward needs no ``-log q``
term: the discriminator already estimates ``log p*(o) - log q_old(o)`` (docs/decisions.md).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from functools import partial

import torch

from vigor.policy.gmm import GaussianMixtures
from vigor.runtime import run_concurrently

#: Status codes of a component update.
OK, FAILED_SURROGATE, FAILED_DUAL, CONSTANT_REWARD = 0, 1, 2, 3


@dataclass
class QuadraticSurrogate:
    """``f(x) ~ -0.5 x^T R x + r^T x + const`` per component; ``R [B, D, D]``, ``r [B, D]``, ``ok [B]``."""

    quadratic: torch.Tensor
    linear: torch.Tensor
    ok: torch.Tensor
    constant_reward: torch.Tensor

    def expectation(self, mean: torch.Tensor, covariance: torch.Tensor) -> torch.Tensor:
        """``E_{N(mean, covariance)}[f] - const`` ``[B]``."""
        R, r = self.quadratic, self.linear
        trace = torch.einsum("bij,bji->b", R, covariance)
        return -0.5 * (trace + torch.einsum("bi,bij,bj->b", mean, R, mean)) + (r * mean).sum(-1)


#: At most this many components' normal equations are formed at once (one chunk) ...
_SURROGATE_CHUNK = 8
#: ... and a chunk's feature matrix stays within this many bytes (planar: 351 features x 512 samples, 0.7 MB
#: per component in float32, so chunks of 8; Panda: 1224 x 1536, 7.5 MB, so one component a chunk). The
#: chunks run concurrently on worker threads, and chunks that stay in the caches ran the Panda's fits 12-20 %
#: faster on two threads than 8-component chunks on intra-op threads (BENCHMARKS.md, "Threads").
_SURROGATE_CHUNK_BYTES = 8 * 2**20
#: The Gram matrix is built from its lower blocks only (it is symmetric and the Cholesky factorisation
#: reads only the lower triangle): with 6 x 6 blocks that is 21 of 36 block products.
_GRAM_BLOCKS = 6


def _lower_gram(features: torch.Tensor) -> torch.Tensor:
    """``F F^T`` for ``features [B, P, S]``, lower triangle and diagonal blocks only (zeros above)."""
    B, P, _ = features.shape
    edges = [round(P * k / _GRAM_BLOCKS) for k in range(_GRAM_BLOCKS + 1)]
    gram = features.new_zeros(B, P, P)
    for a in range(_GRAM_BLOCKS):
        rows = slice(edges[a], edges[a + 1])
        for b in range(a + 1):
            cols = slice(edges[b], edges[b + 1])
            gram[:, rows, cols] = torch.bmm(features[:, rows], features[:, cols].transpose(1, 2))
    return gram


def _solve_normal_equations(
    white: torch.Tensor, targets: torch.Tensor, ridge: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares coefficients of the standardised quadratic features, in float32.

    The normal equations are formed and solved in float32: the Gram matrix is the most expensive step of
    the policy update, and standardised quadratic features of whitened samples are well conditioned
    (condition ~1e2 for 512 samples and 351 features, ~1e3 for 1536 and 1224), so the coefficients keep
    4-6 digits, far below the Monte-Carlo error of the fit. Whitening and the map back to parameter
    space stay in float64.

    Args:
        white: ``[B, D, S]`` whitened samples, coordinate-major; targets: ``[B, S]`` z-scored rewards
            (they sum to 0).

    Returns:
        ``theta [B, P]`` (quadratic terms ``z_i z_{j>=i}`` row by row of the upper triangle, then the
        linear terms; the feature scaling undone) and ``solved [B]``.
    """
    B, D, S = white.shape
    P = D * (D + 1) // 2 + D
    # Feature-major [B, P, S]: every feature is a contiguous row, written in place row by row of the
    # upper triangle (fancy indexing or a concatenation would cost extra passes over the largest array).
    features = torch.empty(B, P, S, dtype=white.dtype, device=white.device)
    offset, squares = 0, []
    for i in range(D):
        torch.mul(white[:, i : i + 1], white[:, i:], out=features[:, offset : offset + D - i])
        squares.append(offset)
        offset += D - i
    features[:, offset:] = white
    # Centre with the expectations under the sampling component (z ~ N(0, I): E[z_i z_j] = delta_ij,
    # E[z_i] = 0): only the squares move, and the exact centring below then subtracts a mean of order
    # S^-1/2 instead of cancelling large terms, with no second pass over the features.
    features[:, squares] -= 1.0
    centre = features.mean(2)  # [B, P]
    gram = _lower_gram(features)
    gram.baddbmm_(centre[:, :, None], centre[:, None, :], alpha=-S)  # sum (f - m)(f - m)^T
    # the targets sum to zero, so the centred and the raw features give the same right-hand side
    rhs = torch.bmm(features, targets[:, :, None])
    std = gram.diagonal(dim1=-2, dim2=-1).clamp_min(1e-30).div(S - 1).sqrt()  # [B, P]
    # standardise the (small) Gram matrix rather than the (large) feature matrix
    gram.div_(std[:, :, None] * std[:, None, :])
    gram.diagonal(dim1=-2, dim2=-1).add_(ridge)
    gram_chol, info = torch.linalg.cholesky_ex(gram)
    # two triangular solves: much faster than cholesky_solve for one right-hand side
    half = torch.linalg.solve_triangular(gram_chol, rhs / std[..., None], upper=False)
    theta = torch.linalg.solve_triangular(gram_chol.transpose(1, 2), half, upper=True)[..., 0] / std
    return theta, info == 0


def fit_quadratic_surrogate(
    samples: torch.Tensor, rewards: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor, ridge: float = 1e-12
) -> QuadraticSurrogate:
    """Least-squares quadratic fit of rewards, in the whitened coordinates of the sampling component.

    Features are the products ``z_i z_j`` (``i <= j``) and ``z_i`` of ``z = L^-1 (x - mu)``, standardised per
    feature; targets are z-scored; the ridge acts on the standardised coefficients (as in the original code).
    The result is mapped back to parameter space and to reward units.

    Args:
        samples: ``[B, S, D]`` samples of each component (``S > D (D + 3) / 2`` for a full-rank fit).
        rewards: ``[B, S]``.
        mean: ``[B, D]`` and chol: ``[B, D, D]`` of the components the samples came from.
        ridge: Tikhonov term on the standardised normal equations.

    Returns:
        The surrogate; ``ok`` is False where the normal equations could not be solved or gave non-finite
        values or a reward is not finite, ``constant_reward`` where all rewards of a component are equal
        and finite (nothing to fit).
    """
    B, S, D = samples.shape
    white = torch.linalg.solve_triangular(chol, (samples - mean[:, None, :]).transpose(-1, -2), upper=False)
    white = white.transpose(-1, -2)  # [B, S, D]
    rows, cols = torch.triu_indices(D, D)
    reward_mean = rewards.mean(1, keepdim=True)
    reward_std = rewards.std(1, keepdim=True)
    # a NaN or infinite reward is a failure of the reward (a diverged discriminator, a broken descriptor),
    # reported as a failed surrogate: it must not pass for a flat reward with nothing to fit
    finite = torch.isfinite(rewards).all(1)
    constant = finite & (reward_std[:, 0] == 0)
    usable = finite & ~constant
    safe_std = torch.where(usable[:, None], reward_std, torch.ones_like(reward_std))
    targets = torch.where(usable[:, None], (rewards - reward_mean) / safe_std, 0.0).float()

    theta = torch.empty(B, rows.numel() + D, dtype=torch.float32, device=samples.device)
    solved = torch.empty(B, dtype=torch.bool, device=samples.device)

    size = max(1, min(_SURROGATE_CHUNK, _SURROGATE_CHUNK_BYTES // (theta.shape[1] * S * 4)))

    def solve(first: int) -> None:
        part = slice(first, first + size)
        chunk = white[part].transpose(1, 2).float().contiguous()
        theta[part], solved[part] = _solve_normal_equations(chunk, targets[part], ridge)

    # each chunk writes its own rows; on the CPU the chunks run on worker threads, one operator thread
    # each, as the reward pass's do (faster than intra-op threads here, and the fit does not depend on the
    # thread count: BENCHMARKS.md, "Threads")
    run_concurrently([partial(solve, first) for first in range(0, B, size)], samples.device)
    theta = theta.to(samples.dtype)

    num_quadratic = rows.numel()
    upper = torch.zeros(B, D, D, dtype=samples.dtype, device=samples.device)
    upper[:, rows, cols] = theta[:, :num_quadratic]
    quadratic_white = -(upper + upper.transpose(-1, -2))  # f = -0.5 z^T R_z z + r_z^T z
    linear_white = theta[:, num_quadratic:]

    # Back to parameter space: R_x = L^-T R_z L^-1, r_x = L^-T r_z + R_x mu; and to reward units.
    eye = torch.eye(D, dtype=samples.dtype, device=samples.device).expand(B, D, D)
    chol_inv = torch.linalg.solve_triangular(chol, eye, upper=False)
    quadratic = chol_inv.transpose(-1, -2) @ quadratic_white @ chol_inv
    quadratic = 0.5 * (quadratic + quadratic.transpose(-1, -2))
    linear = (chol_inv.transpose(-1, -2) @ linear_white[..., None])[..., 0] + (quadratic @ mean[..., None])[
        ..., 0
    ]
    scale = torch.where(usable, reward_std[:, 0], torch.zeros_like(reward_std[:, 0]))
    quadratic, linear = quadratic * scale[:, None, None], linear * scale[:, None]
    ok = solved & torch.isfinite(quadratic).flatten(1).all(-1) & torch.isfinite(linear).all(-1) & usable
    return QuadraticSurrogate(quadratic, linear, ok, constant)


@dataclass
class MoreStep:
    """Result of :func:`more_step` for ``B`` components.

    Attributes:
        mean: ``[B, D]`` and chol: ``[B, D, D]``: the new components (the old ones where the step failed).
        eta: ``[B]`` the Lagrange multiplier of the KL bound (0 where the bound is inactive).
        kl: ``[B]`` ``KL(new || old)`` (0 where the step failed).
        status: ``[B]`` one of ``OK``, ``FAILED_SURROGATE``, ``FAILED_DUAL``, ``CONSTANT_REWARD``.
    """

    mean: torch.Tensor
    chol: torch.Tensor
    eta: torch.Tensor
    kl: torch.Tensor
    status: torch.Tensor


def _gaussian_kl_step(
    eta_total: torch.Tensor,
    old_precision: torch.Tensor,
    old_linear: torch.Tensor,
    old_mean: torch.Tensor,
    old_log_det: torch.Tensor,
    surrogate: QuadraticSurrogate,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """New component for multipliers ``eta_total = eta + 1`` ``[B]`` and its ``KL(new || old)``; the KL is
    ``inf`` where the new precision is not positive definite."""
    D = old_mean.shape[-1]
    precision = old_precision + surrogate.quadratic / eta_total[:, None, None]
    linear = old_linear + surrogate.linear / eta_total[:, None]
    precision_chol, info = torch.linalg.cholesky_ex(precision)
    pd = info == 0
    precision_chol = torch.where(pd[:, None, None], precision_chol, torch.eye(D, dtype=precision.dtype))
    covariance = torch.cholesky_inverse(precision_chol)
    mean = (covariance @ linear[..., None])[..., 0]
    new_log_det = -2.0 * torch.log(torch.diagonal(precision_chol, dim1=-2, dim2=-1)).sum(-1)
    diff = old_mean - mean
    kl = 0.5 * (
        old_log_det
        - new_log_det
        - D
        + torch.einsum("bij,bji->b", old_precision, covariance)
        + torch.einsum("bi,bij,bj->b", diff, old_precision, diff)
    )
    kl = torch.where(pd & torch.isfinite(kl), kl, torch.full_like(kl, float("inf")))
    return mean, covariance, kl, pd


def more_step(
    mean: torch.Tensor,
    chol: torch.Tensor,
    surrogate: QuadraticSurrogate,
    kl_bound: float,
    max_log_eta: float = 12 * 2.302585092994046,
    iterations: int = 30,
) -> MoreStep:
    """KL-bounded update of ``B`` Gaussian components at once.

    Args:
        mean: ``[B, D]``; chol: ``[B, D, D]`` lower Cholesky factors of the old components.
        surrogate: the quadratic reward model of each component.
        kl_bound: ``eps`` in ``KL(new || old) <= eps``.
        max_log_eta: upper end of the bisection on ``log(eta + 1)`` (``eta`` up to 1e12, as the original).
        iterations: bisection steps; 30 shrink the interval of ``log(eta + 1)`` (width 27.6) to 3e-8, so
            the returned (feasible) end has a KL within ~1e-7 of the bound.
    """
    B, D = mean.shape
    old_precision = torch.cholesky_inverse(chol)
    old_linear = (old_precision @ mean[..., None])[..., 0]
    old_log_det = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    args = (old_precision, old_linear, mean, old_log_det, surrogate)

    ones = torch.ones(B, dtype=mean.dtype)
    _, _, kl_at_zero, _ = _gaussian_kl_step(ones, *args)
    bound_inactive = kl_at_zero <= kl_bound
    # Bisection on log(eta + 1): lo always violates the bound (or is 0), hi always satisfies it.
    lo = torch.zeros(B, dtype=mean.dtype)
    hi = torch.full((B,), max_log_eta, dtype=mean.dtype)
    _, _, kl_at_max, _ = _gaussian_kl_step(torch.exp(hi), *args)
    solvable = bound_inactive | (kl_at_max <= kl_bound)
    for _ in range(iterations):
        middle = 0.5 * (lo + hi)
        _, _, kl, _ = _gaussian_kl_step(torch.exp(middle), *args)
        feasible = kl <= kl_bound
        hi = torch.where(feasible, middle, hi)
        lo = torch.where(feasible, lo, middle)
    log_eta_total = torch.where(bound_inactive, torch.zeros_like(hi), hi)
    eta_total = torch.exp(log_eta_total)
    new_mean, new_covariance, kl, _ = _gaussian_kl_step(eta_total, *args)
    new_chol, info = torch.linalg.cholesky_ex(new_covariance)

    status = torch.full((B,), OK, dtype=torch.int64)
    status[~solvable | (info != 0) | ~torch.isfinite(kl) | (kl > kl_bound * (1 + 1e-6))] = FAILED_DUAL
    status[~surrogate.ok] = FAILED_SURROGATE
    status[surrogate.constant_reward] = CONSTANT_REWARD
    success = status == OK
    return MoreStep(
        mean=torch.where(success[:, None], new_mean, mean),
        chol=torch.where(success[:, None, None], new_chol, chol),
        eta=torch.where(success, eta_total - 1.0, torch.zeros_like(eta_total)),
        kl=torch.where(success, kl, torch.zeros_like(kl)),
        status=status,
    )


def update_components(
    policies: GaussianMixtures,
    samples: torch.Tensor,
    rewards: torch.Tensor,
    kl_bound: float,
    timer: Callable[[str], AbstractContextManager] | None = None,
) -> tuple[GaussianMixtures, dict[str, float]]:
    """One KL-bounded VIPS/MORE step of every component of every context (what VIGOR and EM+D-REX share).

    Args:
        policies: ``C`` mixtures of ``K`` components over ``D`` parameters.
        samples: ``[C, K, S, D]`` fresh samples of each component; rewards: ``[C, K, S]`` (or ``[C*K, S]``).
        timer: ``timer(phase)`` context managers timing the ``surrogate`` and ``dual`` phases.

    Returns:
        The updated mixtures (a component whose step failed keeps its parameters) and the step's metrics,
        failures counted (``policy/failed_surrogates``, ``policy/failed_duals``,
        ``policy/skipped_constant_reward``).
    """
    timer = timer or (lambda phase: nullcontext())
    C, K, S, D = samples.shape
    means, chols = policies.means.reshape(C * K, D), policies.chols.reshape(C * K, D, D)
    with timer("surrogate"):
        surrogate = fit_quadratic_surrogate(
            samples.reshape(C * K, S, D), rewards.reshape(C * K, S), means, chols
        )
    with timer("dual"):
        step = more_step(means, chols, surrogate, kl_bound)
    updated = GaussianMixtures(step.mean.reshape(C, K, D), step.chol.reshape(C, K, D, D))
    ok = step.status == OK
    metrics = {
        "policy/mean_kl": float(step.kl[ok].mean()) if ok.any() else 0.0,
        "policy/max_kl": float(step.kl[ok].max()) if ok.any() else 0.0,
        "policy/mean_eta": float(step.eta[ok].mean()) if ok.any() else 0.0,
        "policy/failed_surrogates": int((step.status == FAILED_SURROGATE).sum()),
        "policy/failed_duals": int((step.status == FAILED_DUAL).sum()),
        "policy/skipped_constant_reward": int((step.status == CONSTANT_REWARD).sum()),
        "policy/mean_component_entropy": float(updated.component_entropy().mean()),
    }
    return updated, metrics
