"""EM+D-REX (paper appendix B.1, Table 3; reference spec 6.1), batched over contexts, components and samples.

The baseline learns a reward once and then optimises fresh mixture policies on it:

1. **EM mixtures** (:func:`fit_em_mixtures`): per training context a diagonal-covariance Gaussian mixture
   over the demonstrations' ProMP weights (scikit-learn's EM). 5 demonstrations in 25-48 dimensions make
   full covariances singular, which is why the original used diagonal ones.
2. **Noise-ranked samples** (:func:`noise_ranked_samples`): for the multipliers
   ``m in linspace(1, max_noise_multiplier, noise_levels)`` and every training context,
   ``num_samples // (levels * Ct)`` parameters from the EM mixture with covariances
   ``Sigma * m * base_noise``; their descriptors are ranked by level (less noise ranks higher).
3. **Reward learning** (:func:`learn_reward`): the D-REX ranking ensemble of
   :mod:`vigor.discriminator.ranking` (the VIGOR 1d-CNN with batch norm, pairwise Bradley-Terry loss).
4. **Policy learning** (:func:`drex_iteration`): VIGOR's MORE step on every component of fresh 5-component
   mixtures for the train and test contexts, with the fixed reward ``reward_alpha * R(O(w)) - log q(w)``
   (``q`` the context's current mixture: the VIPS maximum-entropy objective; unlike VIGOR's density-ratio
   reward, R is not a log-density ratio, so the ``-log q`` term is needed, spec 2.4).

The released D-REX crashes before it trains (spec 6.1); this is the intended method, with two further
deliberate differences: ties (pairs at the same noise level) are skipped rather than labelled "first is
better" (pitfall 19), and the rank target is the level index (the original regressed nothing on its
``1/m`` target; only the order matters to the ranking loss).

:func:`train_drex` is the driver, with VIGOR's run-directory contract: the reward is learned first and
checkpointed (a run interrupted later never learns it again; one interrupted while learning it goes on from
its last in-fit checkpoint, at most :data:`REWARD_CHECKPOINT_EVERY_S` old; every epoch of it is a row of
``reward_learning.csv``), then every policy iteration writes its ``metrics.csv`` / ``timings.csv`` rows and
a checkpoint, so a resumed run continues bit-identically.

Shapes: ``L`` noise levels, ``Ct`` training contexts, ``n`` samples per level and context, ``C`` contexts
(train first, then test), ``K`` components, ``S`` samples per component, ``D`` ProMP parameters.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import GaussianMixture

from vigor.config import Config, DrexConfig
from vigor.discriminator.ranking import RankingRewardEnsemble, ranking_quality
from vigor.errors import UserError
from vigor.methods.common import (
    ExperimentData,
    PhaseTimer,
    ProgressCallback,
    run_policy_iterations,
    seed_everything,
    write_results,
)
from vigor.policy.gmm import GaussianMixtures
from vigor.policy.more import update_components
from vigor.runs import RunDirectory
from vigor.tasks.base import Task

#: EM's variance floor (scikit-learn's ``reg_covar``): a component fitted to a single demonstration has
#: exactly this variance in every dimension, i.e. its noisy samples stay within ~1e-3 of that demonstration.
EM_REG_COVAR = 1e-6
#: Stream of the ranked samples' generator (independent of the policy generator, see :func:`train_drex`).
_RANKED_SAMPLES_STREAM = 0xD3E7
#: Seconds between two checkpoints inside reward learning (hours for the paper's Panda and Box Pusher sizes).
REWARD_CHECKPOINT_EVERY_S = 300.0
#: The run directory's per-epoch record of reward learning (see :meth:`RankingRewardEnsemble.fit`).
REWARD_LEARNING_CSV = "reward_learning.csv"
NO_WEIGHTS = "EM+D-REX fits its EM mixtures to the demonstrations' ProMP weights, and this dataset has none"


# ---------------------------------------------------------------------------------------- EM + noise
@dataclass
class EmMixtures:
    """One diagonal Gaussian mixture per training context.

    Attributes:
        weights: ``[Ct, K]``; means: ``[Ct, K, D]``; variances: ``[Ct, K, D]`` (float64).
    """

    weights: torch.Tensor
    means: torch.Tensor
    variances: torch.Tensor

    @property
    def num_components(self) -> int:
        return self.weights.shape[1]


def fit_em_mixtures(expert_weights: np.ndarray, num_components: int, seed: int) -> EmMixtures:
    """EM fit of a ``num_components`` diagonal mixture to each context's demonstrations.

    Args:
        expert_weights: ``[Ct, n, D]`` ProMP parameters of the demonstrations.
        num_components: wanted components; clamped to ``n`` (EM cannot fit more components than points).
        seed: EM's ``random_state`` (k-means initialisation).
    """
    Ct, n, D = expert_weights.shape
    if num_components < 1:
        raise UserError(f"drex.em_components must be positive, got {num_components}")
    K = min(num_components, n)
    weights, means, variances = [], [], []
    for context in expert_weights:
        em = GaussianMixture(K, covariance_type="diag", reg_covar=EM_REG_COVAR, random_state=seed)
        with warnings.catch_warnings():  # a handful of points converge or not; either fit is usable
            warnings.simplefilter("ignore", ConvergenceWarning)
            em.fit(np.asarray(context, dtype=np.float64))
        weights.append(em.weights_)
        means.append(em.means_)
        variances.append(em.covariances_)
    as_tensor = lambda values: torch.as_tensor(np.stack(values), dtype=torch.float64)  # noqa: E731
    return EmMixtures(as_tensor(weights), as_tensor(means), as_tensor(variances))


def noise_multipliers(drex: DrexConfig) -> torch.Tensor:
    """``[L]`` covariance multipliers ``base_noise * linspace(1, max_noise_multiplier, noise_levels)``."""
    levels = torch.linspace(1.0, drex.max_noise_multiplier, drex.noise_levels, dtype=torch.float64)
    return drex.base_noise * levels


def noise_ranked_samples(
    em: EmMixtures, multipliers: torch.Tensor, n: int, generator: torch.Generator
) -> torch.Tensor:
    """``n`` parameters per noise level and context: ``[L, Ct, n, D]``; level ``l`` draws from the EM
    mixture with every covariance scaled by ``multipliers[l]`` (component by the mixture weights)."""
    L, (Ct, _, D) = multipliers.shape[0], em.means.shape
    components = torch.multinomial(em.weights.repeat(L, 1), n, replacement=True, generator=generator)
    components = components.view(L, Ct, n)
    context = torch.arange(Ct).view(1, Ct, 1)
    mean = em.means[context, components]  # [L, Ct, n, D]
    std = (em.variances[context, components] * multipliers.view(L, 1, 1, 1)).sqrt()
    noise = torch.randn(L, Ct, n, D, generator=generator, dtype=torch.float64)
    return mean + std * noise


def ranked_descriptors(
    task: Task, samples: torch.Tensor, train_contexts: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor]:
    """Descriptors ``[L*Ct*n, T, F]`` (float32) of ``samples`` ``[L, Ct, n, D]`` in their contexts, and
    their levels ``[L*Ct*n]`` (0 = least noise)."""
    L, Ct, n, D = samples.shape
    contexts = torch.as_tensor(train_contexts, dtype=torch.float32)
    repeated = contexts.view(1, Ct, 1, -1).expand(L, Ct, n, -1).reshape(L * Ct * n, -1)
    descriptors = task.rollout(samples.reshape(-1, D).float(), repeated)
    levels = torch.arange(L).repeat_interleave(Ct * n)
    return descriptors, levels


def learn_reward(
    config: Config,
    task: Task,
    data: ExperimentData,
    reward: RankingRewardEnsemble,
    checkpoint: Callable[[dict], None] | None = None,
    resume: dict | None = None,
    on_epoch: Callable[[dict[str, float]], None] | None = None,
) -> dict[str, object]:
    """Steps 1-3: EM mixtures, ranked samples, ranking ensemble; trains ``reward`` in place.

    ``checkpoint``, ``resume`` and ``on_epoch`` are those of :meth:`RankingRewardEnsemble.fit` (saved every
    :data:`REWARD_CHECKPOINT_EVERY_S` seconds); the ranked samples are drawn again on resume, from the same
    seed, so the resumed fit sees the same data.

    Besides the per-member validation results of :meth:`RankingRewardEnsemble.fit`, the ensemble's reward
    is scored on fresh held-out samples (``ceil(validation_split * n)`` per level and context) drawn after
    the training samples: ``heldout_spearman`` / ``heldout_pair_accuracy`` (see
    :func:`~vigor.discriminator.ranking.ranking_quality`; 1 is a perfect ranking).

    Returns:
        The ``reward_learning`` entry of ``summary.json``.
    """
    drex = config.drex
    if data.expert_weights is None:
        raise UserError(NO_WEIGHTS)
    if drex.noise_levels < 2:
        raise UserError(f"drex.noise_levels must be at least 2 (something to rank), got {drex.noise_levels}")
    Ct = len(data.train_contexts)
    n = drex.num_samples // (drex.noise_levels * Ct)
    if n < 1:
        raise UserError(
            f"drex.num_samples={drex.num_samples} is fewer than one sample per noise level and context "
            f"({drex.noise_levels} x {Ct})"
        )
    generator = torch.Generator().manual_seed(
        int(np.random.SeedSequence([config.seed, _RANKED_SAMPLES_STREAM]).generate_state(1)[0])
    )
    em = fit_em_mixtures(np.asarray(data.expert_weights), drex.em_components, config.seed)
    multipliers = noise_multipliers(drex)
    descriptors, levels = ranked_descriptors(
        task, noise_ranked_samples(em, multipliers, n, generator), data.train_contexts
    )
    result = reward.fit(descriptors, levels, checkpoint, REWARD_CHECKPOINT_EVERY_S, resume, on_epoch)
    members = result.pop("members")

    n_heldout = max(1, math.ceil(config.discriminator.validation_split * n))
    heldout, heldout_levels = ranked_descriptors(
        task, noise_ranked_samples(em, multipliers, n_heldout, generator), data.train_contexts
    )
    quality = ranking_quality(reward.member_returns(heldout).mean(0), heldout_levels)
    return {
        **result,
        "heldout_spearman": quality["spearman"],
        "heldout_pair_accuracy": quality["pair_accuracy"],
        "em_components": em.num_components,
        "noise_multipliers": multipliers.tolist(),
        "samples_per_level_and_context": n,
        "num_samples": int(levels.numel()),
        "members": members,
    }


# ---------------------------------------------------------------------------------------- policies
@dataclass
class DrexState:
    """Everything a D-REX run carries from one policy iteration to the next (and into a checkpoint)."""

    iteration: int  #: completed policy iterations
    policies: GaussianMixtures  #: one mixture per context, train contexts first
    reward: RankingRewardEnsemble  #: learned once, fixed afterwards
    generator: torch.Generator  #: policy samples
    reward_learning: dict  #: the result of :func:`learn_reward` (with its wall time)
    elapsed_s: float = 0.0


def drex_iteration(
    state: DrexState, task: Task, contexts: torch.Tensor, config: Config, timer: PhaseTimer
) -> dict[str, float]:
    """One MORE update of every component of every context on ``alpha * R(O(w)) - log q(w)``.

    Args:
        contexts: ``[C, c]`` train and test contexts, in the order of ``state.policies``.
    """
    policies, generator = state.policies, state.generator
    C, K, D = policies.means.shape
    with timer("sampling_rollout"):
        samples = policies.sample_per_component(config.policy.samples_per_component, generator)  # [C,K,S,D]
        S = samples.shape[2]
        descriptors = task.rollout(
            samples.reshape(-1, D).float(), contexts.float().repeat_interleave(K * S, dim=0)
        )
    with timer("reward"):
        returns = state.reward.reward(descriptors).reshape(C, K * S)
    with timer("log_density"):
        log_q = policies.log_prob(samples.reshape(C, K * S, D))  # the context's whole mixture
    rewards = (config.drex.reward_alpha * returns - log_q).reshape(C * K, S)
    state.policies, policy_metrics = update_components(
        policies, samples, rewards, config.policy.kl_bound, timer
    )
    return {
        "reward/mean": float(rewards.mean()),
        "reward/std": float(rewards.std(dim=1).mean()),
        "reward/return_mean": float(returns.mean()),
        "reward/neg_log_q_mean": float(-log_q.mean()),
        **policy_metrics,
    }


def _checkpoint(state: DrexState) -> dict:
    return {
        "iteration": state.iteration,
        "policies": state.policies.state_dict(),
        "reward": state.reward.state_dict(),
        "reward_learning": state.reward_learning,
        "generator": state.generator.get_state(),
        "torch_rng": torch.get_rng_state(),
        "elapsed_s": state.elapsed_s,
    }


def _restore(state: DrexState, checkpoint: dict) -> None:
    if "reward" not in checkpoint:
        raise UserError("checkpoint holds no D-REX reward networks (is this a drex run?)")
    state.iteration = checkpoint["iteration"]
    state.policies = GaussianMixtures.from_state_dict(checkpoint["policies"])
    state.reward.load_state_dict(checkpoint["reward"])
    state.reward_learning = checkpoint["reward_learning"]
    state.generator.set_state(checkpoint["generator"])
    torch.set_rng_state(checkpoint["torch_rng"])
    state.elapsed_s = checkpoint["elapsed_s"]


def _reward_learning_columns(info: dict) -> dict[str, float]:
    keys = (
        "epochs",
        "best_epoch",
        "loss",
        "validation_loss",
        "validation_spearman",
        "validation_pair_accuracy",
        "heldout_spearman",
        "heldout_pair_accuracy",
    )
    return {f"reward_learning/{key}": float(info[key]) for key in keys}


def train_drex(
    config: Config,
    task: Task,
    data: ExperimentData,
    run: RunDirectory,
    resume: bool = False,
    progress: ProgressCallback | None = None,
) -> dict[str, object]:
    """Run EM+D-REX: learn the reward, then ``config.iterations`` policy updates; return the summary.

    The policies are initialised from the policy generator exactly as VIGOR's (same seed, same initial
    mixtures); the ranked samples come from their own generator derived from the seed.
    """
    generator = seed_everything(config.seed)
    contexts = torch.as_tensor(data.contexts, dtype=torch.float64)
    if data.expert_weights is None:  # checked before anything else is built
        raise UserError(NO_WEIGHTS)
    policies = GaussianMixtures.initial(
        len(contexts),
        config.policy.num_components,
        task.promp.num_params,
        config.policy.init_mean_std,
        config.policy.init_covariance,
        generator,
    )
    reward = RankingRewardEnsemble(config.discriminator, task.num_features, task.num_steps, config.seed)
    state = DrexState(0, policies, reward, generator, {})
    checkpoint = run.load_checkpoint() if resume else None
    if checkpoint is not None and "reward_fit" not in checkpoint:
        _restore(state, checkpoint)
    else:  # learn the reward, or go on learning it from where an interrupted run left off
        partial = checkpoint["reward_fit"] if checkpoint is not None else None
        earlier_s = checkpoint["elapsed_s"] if checkpoint is not None else 0.0
        started = time.perf_counter()

        # the epochs after the in-fit checkpoint are learned again
        epochs_kept = RankingRewardEnsemble.completed_epochs(partial) if partial else 0
        run.truncate_rows(REWARD_LEARNING_CSV, epochs_kept - 1)

        def elapsed_s() -> float:
            return earlier_s + time.perf_counter() - started

        def save_partial(fit_state: dict) -> None:
            run.save_checkpoint({"reward_fit": fit_state, "elapsed_s": elapsed_s()})

        def log_epoch(row: dict[str, float]) -> None:
            run.append_row(REWARD_LEARNING_CSV, {**row, "wall_time_s": elapsed_s()})

        state.reward_learning = learn_reward(config, task, data, reward, save_partial, partial, log_epoch)
        state.reward_learning["wall_time_s"] = elapsed_s()
        state.elapsed_s = state.reward_learning["wall_time_s"]
        run.save_checkpoint(_checkpoint(state))  # iteration 0: the reward is never learned twice

    def update(timer: PhaseTimer) -> dict[str, float]:
        return drex_iteration(state, task, contexts, config, timer)

    splits = run_policy_iterations(
        config, task, data, run, state, update, lambda: _checkpoint(state), progress,
        first_row=_reward_learning_columns(state.reward_learning),
        first_timings={"reward_learning": state.reward_learning["wall_time_s"]},
    )  # fmt: skip
    summary = write_results(run, config, task, data, splits, state.elapsed_s)
    summary["reward_learning"] = state.reward_learning
    run.write_summary(summary)
    return summary
