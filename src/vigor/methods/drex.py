"""EM+D-REX (paper appendix B.1, Table 3), batched over contexts, components and samples.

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
4. **Policy learning** (:func:`ranking_score`): VIGOR's MORE step on every component of fresh 5-component
   mixtures for the train and test contexts, with the fixed reward ``reward_alpha * R(O(w)) - log q(w)``
   (``q`` the context's current mixture: the VIPS maximum-entropy objective; unlike VIGOR's density-ratio
   reward, R is not a log-density ratio, so the ``-log q`` term is needed).

The released D-REX crashes before it trains; this is the intended method, with two further
deliberate differences: ties (pairs at the same noise level) are skipped rather than labelled "first is
better", and the rank target is the level index (the original regressed nothing on its
``1/m`` target; only the order matters to the ranking loss).

:class:`Drex` is the method: the reward is learned in its one-off phase (:meth:`Drex.prepare`) and
checkpointed (a run interrupted later never learns it again; one interrupted while learning it goes on from
its last in-fit checkpoint, at most :data:`REWARD_CHECKPOINT_EVERY_S` old; every epoch of it is a row of
``reward_learning.csv``); the policy iterations run in the shared driver, so a resumed run continues
bit-identically.

Shapes: ``L`` noise levels, ``Ct`` training contexts, ``n`` samples per level and context, ``C`` contexts
(train first, then test), ``K`` components, ``S`` samples per component, ``D`` ProMP parameters.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from vigor.config import Config
from vigor.demos.split import ExperimentData
from vigor.discriminator.ranking import RankingRewardEnsemble, ranking_quality
from vigor.errors import NumericalFailure, UserError
from vigor.evaluation import evaluation_bytes
from vigor.methods.driver import Method, RunClock, interrupted, provenance
from vigor.methods.policy_search import (
    ComponentScore,
    improve_components,
    initial_policies,
    policy_update_bytes,
)
from vigor.policy.gmm import GaussianMixtures
from vigor.runs import RunDirectory
from vigor.runtime import PhaseTimer, seed_everything, stop_requested
from vigor.settings import DrexConfig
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
    #: contexts whose EM stopped at scikit-learn's iteration limit unconverged (its fit is used all the same)
    unconverged_contexts: int = 0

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
    # scikit-learn only here: checking a config of EM+D-REX (`vigor sweep --dry-run`, `vigor settings`)
    # imports this module, and scikit-learn takes longer to import than the rest of such a command
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    Ct, n, D = expert_weights.shape
    K = min(num_components, n)
    weights, means, variances, unconverged = [], [], [], 0
    for context in expert_weights:
        em = GaussianMixture(K, covariance_type="diag", reg_covar=EM_REG_COVAR, random_state=seed)
        with warnings.catch_warnings():  # a handful of points converge or not; either fit is usable, and
            warnings.simplefilter("ignore", ConvergenceWarning)  # the summary counts the ones that did not
            em.fit(np.asarray(context, dtype=np.float64))
        weights.append(em.weights_)
        means.append(em.means_)
        variances.append(em.covariances_)
        unconverged += not em.converged_
    as_tensor = lambda values: torch.as_tensor(np.stack(values), dtype=torch.float64)  # noqa: E731
    return EmMixtures(as_tensor(weights), as_tensor(means), as_tensor(variances), unconverged)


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
    Ct = len(data.train_contexts)
    n = drex.num_samples // (drex.noise_levels * Ct)  # at least 1 (vigor.settings.check_config)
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
        # a component with next to no weight: fewer distinct demonstrations than components in a context
        "em_smallest_weight": float(em.weights.min()),
        "em_unconverged_contexts": em.unconverged_contexts,
        "noise_multipliers": multipliers.tolist(),
        "samples_per_level_and_context": n,
        "num_samples": int(levels.numel()),
        "members": members,
    }


# ---------------------------------------------------------------------------------------- policies
def ranking_score(
    policies: GaussianMixtures, reward: RankingRewardEnsemble, alpha: float, timer: PhaseTimer
) -> ComponentScore:
    """The score of EM+D-REX's policy step (:func:`~vigor.methods.policy_search.improve_components`) of
    ``policies`` (``C`` mixtures): ``alpha * R(O(w)) - log q(w)``, ``q`` the context's whole mixture."""
    C, K, D = policies.means.shape

    def score(samples: torch.Tensor, descriptors: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        with timer("reward"):
            returns = reward.reward(descriptors).reshape(C, -1)
        with timer("log_density"):
            log_q = policies.log_prob(samples.reshape(C, -1, D))
        rewards = (alpha * returns - log_q).reshape(C * K, -1)
        return rewards, {
            "reward/return_mean": float(returns.mean()),
            "reward/neg_log_q_mean": float(-log_q.mean()),
        }

    return score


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


class Drex(Method):
    """EM+D-REX (module docstring). The policies are initialised from the policy generator exactly as
    VIGOR's (same seed, same initial mixtures); the ranked samples come from their own generator derived
    from the seed."""

    name = "drex"
    tables = (REWARD_LEARNING_CSV,)

    def setup(self) -> None:
        config, task = self.config, self.task
        if self.data.expert_weights is None:  # checked before anything else is built
            raise UserError(NO_WEIGHTS)
        self.generator = seed_everything(config.seed)
        self.contexts = torch.as_tensor(self.data.contexts, dtype=torch.float64)
        self._policies = initial_policies(config, task, len(self.contexts), self.generator)
        self.reward = RankingRewardEnsemble(
            config.discriminator, task.num_features, task.num_steps, config.seed
        )
        self.reward_learning: dict = {}  #: the result of :func:`learn_reward` (with its wall time)

    def prepare(
        self, run: RunDirectory, checkpoint: dict | None, clock: RunClock, save: Callable[[], None]
    ) -> None:
        """Learn the reward, or go on learning it from the in-fit checkpoint of an interrupted run; then
        checkpoint at iteration 0, so that the reward is never learned twice."""
        if self.reward_learning:  # restored from a checkpoint after reward learning
            return
        partial = checkpoint.get("reward_fit") if checkpoint is not None else None
        # the epochs after the in-fit checkpoint are learned again
        epochs_kept = RankingRewardEnsemble.completed_epochs(partial) if partial else 0
        run.truncate_rows(REWARD_LEARNING_CSV, epochs_kept - 1)

        def save_partial(fit_state: dict) -> None:
            # an epoch that left the fit's state non-finite (a member diverging, which early stopping may
            # still undo; the fit's end decides, vigor.discriminator.ranking) keeps the previous in-fit
            # checkpoint, the last one a resume could load
            with contextlib.suppress(NumericalFailure):
                run.save_checkpoint(
                    {
                        "reward_fit": fit_state,
                        "elapsed_s": clock(),
                        "made_from": provenance(self.config, self.data),
                    }
                )
            if stop_requested():
                raise interrupted(run, "during reward learning")

        def log_epoch(row: dict[str, float]) -> None:
            run.append_row(REWARD_LEARNING_CSV, {**row, "wall_time_s": clock()})

        self.reward_learning = learn_reward(
            self.config, self.task, self.data, self.reward, save_partial, partial, log_epoch
        )
        self.reward_learning["wall_time_s"] = clock()
        save()

    def memory_bytes(self) -> int:
        config, task = self.config, self.task
        ranked = config.drex.num_samples * task.num_steps * task.num_features * 4
        contexts, samples = len(self.data.contexts), config.evaluation.samples_per_component
        return (
            policy_update_bytes(config, task, contexts)
            + 4 * ranked
            + evaluation_bytes(task, contexts, config.policy.num_components, samples)
        )

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        score = ranking_score(self._policies, self.reward, self.config.drex.reward_alpha, timer)
        self._policies, metrics = improve_components(
            self._policies, score, self.generator, self.task, self.contexts, self.config, timer
        )
        if iteration == 0:  # the one-off reward learning belongs to the first row
            metrics.update(_reward_learning_columns(self.reward_learning))
            timer.seconds["reward_learning"] = self.reward_learning["wall_time_s"]
        return metrics

    def policies(self) -> GaussianMixtures:
        return self._policies

    def state_dict(self) -> dict:
        return {
            "policies": self._policies.state_dict(),
            "reward": self.reward.state_dict(),
            "reward_learning": self.reward_learning,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self._policies = GaussianMixtures.from_state_dict(state["policies"])
        self.reward.load_state_dict(state["reward"])
        self.reward_learning = state["reward_learning"]
        self.generator.set_state(state["generator"])

    def summary_extras(self) -> dict:
        return {"reward_learning": self.reward_learning}
