"""State-action behavioural cloning: BC(S) and BC-GMM(S) (paper appendix E.2, Tables 4 and 5).

The examples are the expert transitions (:func:`vigor.envs.experiment_transitions`): the demonstrations'
actions (finite differences of their planned trajectories, normalised to ``[-1, 1]``) with the
observations of the environment replaying them, at the train contexts. imitation's ``bc.BC`` trains the
policy: minibatches of ``bc.batch_size`` from a fresh shuffle every epoch (last incomplete batch dropped),
Adam at ``bc.learning_rate``, loss = mean negative log-likelihood - ``bc.entropy_weight`` x entropy.

Noise injection (``bc.noisy_replays``, DART; off in the paper's configs): the transitions also hold
replays of every demonstration whose executed actions carry noise of std ``bc.noise_std``, labelled with
the action that returns to the demonstration (:func:`vigor.envs.replay_transitions`). Plain BC sees only
states on the demonstrations and drifts off them in closed loop (compounding errors, docs/decisions.md);
the noisy replays teach it the way back.

* BC(S): SB3's ``ActorCriticPolicy``, an MLP (``bc.layers`` x ``bc.width``, Tanh) to a diagonal Gaussian
  with a state-independent log-std;
* BC-GMM(S): :class:`vigor.envs.MixturePolicy`, the same MLP to a mixture of ``bc.num_components``
  Gaussians, its categorical weights trained or uniform (``bc.train_mixture_weights``).

In the shared driver one iteration is a block of about 1/30 of ``bc.epochs`` epochs (a ``metrics.csv`` row
with the full-data loss terms, a checkpoint); the shuffles come from torch's global generator, which the
driver checkpoints, so a resumed run continues bit-identically. The minibatches are cut from whole-epoch
tensors (:class:`ShuffledBatches`) in the order imitation's own DataLoader would draw, which collated them
sample by sample (half of a training step's time). Evaluation is closed loop in the
environment (:mod:`.state_action`), BC-GMM(S) with one fixed component per trajectory.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from vigor.errors import UserError
from vigor.evaluation import PolicyEvaluation
from vigor.methods.driver import Method, RunClock
from vigor.methods.state_action import (
    closed_loop_bytes,
    env_options,
    envs,
    estimated_observation_size,
    evaluate_splits_closed_loop,
    imitation_logger,
    mlp_parameters,
    state_action_bytes,
)
from vigor.runs import RunDirectory
from vigor.runtime import PhaseTimer, seed_everything

#: Metrics rows per run.
LOG_BLOCKS = 30
#: The stream of the noise injection's generator, ``default_rng([seed, NOISE_STREAM])``.
NOISE_STREAM = 0xDA27


class ShuffledBatches:
    """imitation's minibatches of the expert transitions, cut from whole tensors: every pass a fresh order,
    full batches of ``batch_size`` (the rest dropped).

    The orders are exactly those of the ``DataLoader(shuffle=True, drop_last=True)`` that imitation builds
    from a ``Transitions`` object, drawn from torch's global generator in the same way (each pass: the
    loader's base seed, then the sampler's seed, then a permutation from a generator of that seed;
    ``tests/test_state_action.py`` trains both ways and compares the weights bit for bit), without its
    collation of ``batch_size`` per-sample dicts per batch.

    Args:
        obs: ``[n, ...]`` and acts: ``[n, ...]`` numpy arrays of the transitions.
        batch_size: ``1 <= batch_size <= n``.
    """

    def __init__(self, obs: np.ndarray, acts: np.ndarray, batch_size: int) -> None:
        self.obs, self.acts = torch.as_tensor(obs), torch.as_tensor(acts)
        self.batch_size = batch_size

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        torch.empty((), dtype=torch.int64).random_()  # the loader iterator's base seed (drawn, unused)
        return self._batches()

    def _batches(self) -> Iterator[dict[str, torch.Tensor]]:
        n, b = len(self.obs), self.batch_size
        seed = int(torch.empty((), dtype=torch.int64).random_().item())
        order = torch.randperm(n, generator=torch.Generator().manual_seed(seed))
        for start in range(0, n - b + 1, b):
            index = order[start : start + b]
            yield {"obs": self.obs[index], "acts": self.acts[index]}


class StateBC(Method):
    """BC(S): a diagonal-Gaussian SB3 policy cloned from the expert transitions (module docstring)."""

    name = "bc-s"
    progress_unit = "epochs"

    def memory_bytes(self) -> int:
        bc, task = self.config.bc, self.task
        heads = bc.num_components * (2 * task.promp.num_dof + 1)
        parameters = mlp_parameters(estimated_observation_size(task), bc.layers, bc.width, heads)
        samples = self.config.evaluation.samples_per_component
        return state_action_bytes(
            task, self.data, (bc.noisy_replays + 1) * task.num_steps, parameters
        ) + closed_loop_bytes(task, self.data, samples, bc.width, bc.num_components)

    def setup(self) -> None:
        config, bc = self.config, self.config.bc
        seed_everything(config.seed)
        self.options = env_options(config.env, self.task)
        self.transitions = envs().experiment_transitions(
            self.task, self.data, **self.options, noisy_replays=bc.noisy_replays, noise_std=bc.noise_std,
            rng=np.random.default_rng([config.seed, NOISE_STREAM]),
        )  # fmt: skip
        if not 1 <= bc.batch_size <= len(self.transitions):
            raise UserError(
                f"bc.batch_size={bc.batch_size}: must be in [1, {len(self.transitions)}] (the transitions)"
            )
        self.trainer = self._trainer(imitation_logger(None))
        self.epoch = 0
        self.block_epochs = max(1, math.ceil(bc.epochs / LOG_BLOCKS))

    def _trainer(self, logger: Any) -> Any:
        from gymnasium import spaces  # the baselines extra
        from imitation.algorithms import bc as imitation_bc
        from stable_baselines3.common.policies import ActorCriticPolicy

        config, bc = self.config, self.config.bc
        transitions = self.transitions
        observation_space = spaces.Box(-np.inf, np.inf, transitions.obs.shape[1:], np.float32)
        action_space = spaces.Box(-1.0, 1.0, transitions.acts.shape[1:], np.float32)
        kwargs: dict[str, Any] = {
            "observation_space": observation_space,
            "action_space": action_space,
            "lr_schedule": lambda _: bc.learning_rate,
            "net_arch": dict(pi=[bc.width] * bc.layers, vf=[]),
            "activation_fn": torch.nn.Tanh,
            "log_std_init": bc.log_std_init,
        }
        if self.name == "bc-s":
            policy = ActorCriticPolicy(**kwargs)
        else:
            policy = envs().MixturePolicy(
                **kwargs, num_components=bc.num_components, train_weights=bc.train_mixture_weights
            )
        # imitation checks the first batch of the loader it is given: that batch's draws are taken back, so
        # the run's shuffles are those of imitation's own loader
        rng_state = torch.get_rng_state()
        trainer = imitation_bc.BC(
            observation_space=observation_space,
            action_space=action_space,
            rng=np.random.default_rng(config.seed),
            policy=policy,
            demonstrations=ShuffledBatches(transitions.obs, transitions.acts, bc.batch_size),
            batch_size=bc.batch_size,
            optimizer_kwargs={"lr": bc.learning_rate},
            ent_weight=bc.entropy_weight,
            device="cpu",
            custom_logger=logger,
        )
        torch.set_rng_state(rng_state)
        return trainer

    def prepare(self, run: RunDirectory, checkpoint: dict | None, clock: RunClock, save: Any) -> None:
        """Send imitation's logger into the run directory (one folder per start of the run)."""
        start = 0 if checkpoint is None else int(checkpoint.get("iteration", 0))
        logger = imitation_logger(run.path / "imitation" / f"from-iteration-{start}")
        self.trainer.logger = logger
        self.trainer._bc_logger = type(self.trainer._bc_logger)(logger)

    @property
    def num_iterations(self) -> int:
        return math.ceil(self.config.bc.epochs / self.block_epochs)

    def finished(self, iteration: int) -> bool:
        return self.epoch >= self.config.bc.epochs

    def progress(self, iteration: int) -> tuple[int, int]:
        return self.epoch, self.config.bc.epochs

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        epochs = min(self.block_epochs, self.config.bc.epochs - self.epoch)
        with timer("training"), warnings.catch_warnings():
            # imitation's loss logging converts a tensor that requires grad to a float
            warnings.filterwarnings("ignore", message=".*requires_grad.*", category=UserWarning)
            self.trainer.train(n_epochs=epochs, progress_bar=False, log_interval=10**9)
        self.epoch += epochs
        return {**self.loss_terms(), "bc/epochs": self.epoch}

    def loss_terms(self) -> dict[str, float]:
        """imitation's BC loss terms on all expert transitions."""
        with torch.no_grad():
            terms = self.trainer.loss_calculator(
                self.trainer.policy, torch.tensor(self.transitions.obs), torch.tensor(self.transitions.acts)
            )
        return {
            "bc/loss": float(terms.loss),
            "bc/neglogp": float(terms.neglogp),
            "bc/entropy": float(terms.entropy) if terms.entropy is not None else math.nan,
        }

    def evaluate(self, iteration: int) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
        config = self.config
        return evaluate_splits_closed_loop(
            self.task, self.trainer.policy, self.data, config.evaluation.samples_per_component,
            config.seed, iteration, self.options, config.bc.actions,
        )  # fmt: skip

    def state_dict(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "policy": self.trainer.policy.state_dict(),
            "optimizer": self.trainer.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.trainer.policy.load_state_dict(state["policy"])
        self.trainer.optimizer.load_state_dict(state["optimizer"])
        self.epoch = int(state["epoch"])


class StateMixtureBC(StateBC):
    """BC-GMM(S): a mixture-density SB3 policy cloned from the expert transitions (module docstring)."""

    name = "bcgmm-s"
