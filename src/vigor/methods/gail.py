"""GAIL (paper appendix E.2, Table 8): imitation's ``adversarial.gail.GAIL`` with a ``BasicRewardNet``
discriminator and a Stable-Baselines3 ``PPO`` generator on the batched vector environment, run as the
paper's code ran it.

One iteration of the shared driver is one GAIL round: a PPO rollout of ``gail.n_steps`` steps in each of
``gail.num_envs`` episodes in lockstep (with PPO's update on it), then ``gail.discriminator_updates``
discriminator steps on ``gail.discriminator_batch_size`` expert and as many generator transitions. The
paper's code ran one environment of 2048 steps per round (488 rounds for 1e6 steps), two discriminator
updates per round with Adam at 1e-3 (imitation's defaults then); the packaged configs keep those 2048
steps per round as 8 x 256 (the batched environment's speed) and the discriminator settings.
The generator's reward is imitation's GAIL reward from the discriminator's logits; the environment's own
reward is never used. The expert transitions are the demonstrations replayed through the environment
(:func:`vigor.envs.experiment_transitions`, actions normalised to ``[-1, 1]``); the generator's episodes
start at the train contexts (``gail.contexts: train``, where the expert data is) or at contexts drawn
from the task (``sampled``).

**Normalisation** (``gail.normalize``): the imitation of the paper's code (its master branch of early
2022) ran the generator in SB3's ``VecNormalize``: observations (running mean and variance, which the
expert observations of each discriminator batch are normalised with too) and rewards (the running
discounted return's variance). ``obs_reward`` (the default) does that, ``obs`` only the observations;
with either the discriminator sees those normalised observations and raw actions, as then. ``none``
normalises nothing for the generator and gives the discriminator imitation's ``RunningNorm`` on its
inputs instead. Evaluation feeds the policy the observations normalised with the statistics of
training (they are part of the checkpoint).

**Checkpoints** hold only what the libraries expose: the PPO policy (with its value network) and its
Adam state, the reward net and its Adam state, ``VecNormalize``'s running statistics, PPO's time-step
counter, the environments' and the expert sampler's generators and NumPy's global generator (PPO's
minibatch shuffles and imitation's replay-buffer draws use it; torch's is the driver's). A run resumes at
a round boundary bit-identically, because **every round starts with fresh episodes**: the generator's
environment is reset before each rollout (SB3's ``set_env(..., force_reset=True)``), so no in-flight
episode, buffered partial trajectory or last observation lives inside SB3 or imitation across rounds.
The episodes cut at the end of a round (256 steps are 8 planar episodes and 16 steps) are truncated as
any PPO rollout's end is, bootstrapped from the value of their last observation. Expert minibatches are
drawn without replacement from a fresh shuffle per pass (as imitation's data loader) by our sampler,
handed to imitation's ``train_disc`` round by round.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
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
    numpy_global_state,
    set_numpy_global_state,
    state_action_bytes,
)
from vigor.runs import RunDirectory
from vigor.runtime import PhaseTimer, seed_everything


class ExpertBatches:
    """Expert minibatches (imitation's ``TransitionMapping``): each pass over the ``M`` transitions in a
    fresh random order, ``batch_size`` at a time, the last incomplete batch dropped."""

    def __init__(self, transitions: Any, batch_size: int, seed: int) -> None:
        self.arrays = {
            "obs": transitions.obs,
            "acts": transitions.acts,
            "next_obs": transitions.next_obs,
            "dones": transitions.dones,
        }
        self.batch_size = batch_size
        self.rng = np.random.default_rng([seed, 0x6A11])
        self.order = np.zeros(0, dtype=np.int64)
        self.position = 0

    def batch(self, observe: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """The next minibatch, its ``obs`` and ``next_obs`` mapped by ``observe`` (the generator's
        observation normalisation at this moment) when given."""
        if self.position + self.batch_size > len(self.order):
            self.order, self.position = self.rng.permutation(len(self.arrays["obs"])), 0
        index = self.order[self.position : self.position + self.batch_size]
        self.position += self.batch_size
        batch = {key: value[index] for key, value in self.arrays.items()}
        if observe is not None:
            batch["obs"], batch["next_obs"] = observe(batch["obs"]), observe(batch["next_obs"])
        return batch

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "order": self.order.tolist(), "position": self.position}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.order = np.asarray(state["order"], dtype=np.int64)
        self.position = int(state["position"])


def _running_stats(stats: Any) -> dict[str, torch.Tensor]:
    """SB3's ``RunningMeanStd`` as tensors (weights-only checkpoints hold no numpy arrays)."""
    return {
        "mean": torch.as_tensor(np.array(stats.mean, dtype=np.float64)),
        "var": torch.as_tensor(np.array(stats.var, dtype=np.float64)),
        "count": torch.tensor(float(stats.count), dtype=torch.float64),
    }


def _load_running_stats(stats: Any, state: dict[str, torch.Tensor]) -> None:
    stats.mean = state["mean"].numpy().copy()
    stats.var = state["var"].numpy().copy()
    stats.count = float(state["count"])


class Gail(Method):
    """GAIL with a PPO generator (module docstring)."""

    name = "gail"
    progress_unit = "time-steps"

    @property
    def round_steps(self) -> int:
        return self.config.gail.n_steps * self.config.gail.num_envs

    @property
    def num_iterations(self) -> int:
        return max(1, self.config.gail.total_timesteps // self.round_steps)

    def progress(self, iteration: int) -> tuple[int, int]:
        return iteration * self.round_steps, self.num_iterations * self.round_steps

    def memory_bytes(self) -> int:
        """The libraries, PPO's policy and value networks and the discriminator with their Adam states and
        checkpoint copies, the expert transitions (:func:`state_action_bytes`), and per round PPO's
        rollout buffer (float32 observations, actions and 6 scalars per step) and imitation's generator
        samples for the discriminator (observations twice, actions and done flags, float64, two copies
        while they are converted), and the evaluation (:func:`closed_loop_bytes`). Measured against peaks
        in benchmarks/memory_estimate.py."""
        gail, task = self.config.gail, self.task
        observation, action = estimated_observation_size(task), task.promp.num_dof
        hidden = (gail.policy_layers, gail.policy_width)
        parameters = (
            mlp_parameters(observation, *hidden, action) + action  # actor and its log std
            + mlp_parameters(observation, *hidden, 1)  # critic
            + mlp_parameters(observation + action, gail.discriminator_layers, gail.discriminator_width, 1)
        )  # fmt: skip
        rollout = self.round_steps * (observation + action + 6) * 4
        samples = self.round_steps * (2 * observation + action + 1) * 8 * 2
        evaluation = closed_loop_bytes(
            task, self.data, self.config.evaluation.samples_per_component, gail.policy_width, 1
        )
        return (
            state_action_bytes(task, self.data, task.num_steps, parameters) + rollout + samples + evaluation
        )

    def setup(self) -> None:
        from imitation.algorithms.adversarial.gail import GAIL
        from imitation.rewards.reward_nets import BasicRewardNet
        from imitation.util.networks import RunningNorm
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecNormalize

        config, gail = self.config, self.config.gail
        seed_everything(config.seed)
        np.random.seed(config.seed)  # noqa: NPY002 - SB3 and imitation draw from NumPy's global generator
        module = envs()
        self.options = env_options(config.env, self.task)
        self.transitions = module.experiment_transitions(self.task, self.data, **self.options)
        if gail.discriminator_batch_size > len(self.transitions):  # imitation's ValueError otherwise
            raise UserError(
                f"gail.discriminator_batch_size={gail.discriminator_batch_size}: must be at most "
                f"{len(self.transitions)} (the expert transitions)"
            )
        contexts = self.data.train_contexts if gail.contexts == "train" else None
        self.venv = module.VigorVecEnv(
            self.task, gail.num_envs, seed=config.seed, contexts=contexts, **self.options
        )
        self.observation_norm = None
        generator_env = self.venv
        if gail.normalize != "none":
            self.observation_norm = VecNormalize(self.venv, norm_obs=True, norm_reward=False)
            generator_env = self.observation_norm
        self.ppo = PPO(
            "MlpPolicy", generator_env, learning_rate=gail.policy_learning_rate, n_steps=gail.n_steps,
            batch_size=gail.policy_batch_size, n_epochs=gail.policy_epochs,
            policy_kwargs={"net_arch": {"pi": [gail.policy_width] * gail.policy_layers,
                                        "vf": [gail.policy_width] * gail.policy_layers},
                           "log_std_init": gail.log_std_init},
            seed=config.seed, device="cpu", verbose=0,
        )  # fmt: skip
        reward_net = BasicRewardNet(
            generator_env.observation_space, generator_env.action_space,
            normalize_input_layer=RunningNorm if gail.normalize == "none" else None,
            hid_sizes=(gail.discriminator_width,) * gail.discriminator_layers,
        )  # fmt: skip
        optimizers: list[torch.optim.Optimizer] = []

        def discriminator_optimizer(parameters: Any, **kwargs: Any) -> torch.optim.Optimizer:
            # imitation builds the discriminator's optimiser itself; this keeps a public handle on it
            optimizers.append(torch.optim.Adam(parameters, **kwargs))
            return optimizers[-1]

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Monitor.*")  # episode statistics come from info
            self.gail = GAIL(
                demonstrations=self.transitions.to_imitation(), demo_batch_size=gail.discriminator_batch_size,
                venv=generator_env, gen_algo=self.ppo, reward_net=reward_net,
                n_disc_updates_per_round=gail.discriminator_updates,
                disc_opt_cls=discriminator_optimizer,
                disc_opt_kwargs={"lr": gail.discriminator_learning_rate},
                custom_logger=imitation_logger(None), allow_variable_horizon=False,
            )  # fmt: skip
        self.discriminator_optimizer = optimizers[0]
        self.reward_norm = None
        if gail.normalize == "obs_reward":
            # around imitation's reward wrapper: PPO learns from the normalised GAIL reward
            self.reward_norm = VecNormalize(self.gail.venv_wrapped, norm_obs=False, norm_reward=True)
            self.gail.venv_train = self.reward_norm
        self.expert = ExpertBatches(self.transitions, gail.discriminator_batch_size, config.seed)

    def observe(self, observations: np.ndarray) -> np.ndarray:
        """The policy's (and the discriminator's) view of raw observations ``[N, F]``: normalised with the
        generator's running statistics (without updating them) where ``gail.normalize`` says so."""
        if self.observation_norm is None:
            return observations
        return self.observation_norm.normalize_obs(observations).astype(observations.dtype, copy=False)

    def prepare(self, run: RunDirectory, checkpoint: dict | None, clock: RunClock, save: Any) -> None:
        """Send imitation's (and PPO's) logger into the run directory, one folder per start of the run."""
        start = 0 if checkpoint is None else int(checkpoint.get("iteration", 0))
        self.gail.logger = imitation_logger(run.path / "imitation" / f"from-iteration-{start}")

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        from imitation.util import networks

        gail = self.gail
        with timer("generator"):
            self.ppo.set_env(gail.venv_train, force_reset=True)  # fresh episodes (module docstring)
            gail.train_gen(self.round_steps)
        with timer("discriminator"), networks.training(gail.reward_train):
            stats = [self.train_discriminator() for _ in range(self.config.gail.discriminator_updates)]
        gail.logger.dump(iteration)
        row = {"gail/timesteps": float(self.ppo.num_timesteps)}
        for key in ("disc_loss", "disc_acc", "disc_acc_expert", "disc_acc_gen"):
            row[f"gail/{key}"] = float(np.mean([s[key] for s in stats]))
        return row

    def train_discriminator(self) -> dict[str, float]:
        """One discriminator update (imitation's ``train_disc``) on our next expert minibatch, normalised
        as the generator's observations are, and generator transitions of the last round; its stats."""
        return self.gail.train_disc(expert_samples=self.expert.batch(self.observe))

    def evaluate(self, iteration: int) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
        config = self.config
        return evaluate_splits_closed_loop(
            self.task, self.ppo.policy, self.data, config.evaluation.samples_per_component,
            config.seed, iteration, self.options, config.gail.actions, self.observe,
        )  # fmt: skip

    def discriminator_accuracy(self, expert: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> float:
        """The fraction of ``expert`` and ``other`` transitions (``obs``, ``acts``, ``next_obs``, ``dones``,
        each ``[M, ...]``, as the discriminator sees them) the discriminator classifies right (expert:
        logit > 0)."""
        gail = self.gail
        with torch.no_grad():
            logits = [
                gail.logits_expert_is_high(
                    *gail.reward_train.preprocess(
                        batch["obs"], batch["acts"], batch["next_obs"], batch["dones"]
                    ),
                    None,
                )
                for batch in (expert, other)
            ]
        right = torch.cat([logits[0] > 0, logits[1] <= 0])
        return float(right.double().mean())

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        ppo = self.ppo
        return {
            "policy": ppo.policy.state_dict(),
            "policy_optimizer": ppo.policy.optimizer.state_dict(),
            "reward_net": self.gail.reward_train.state_dict(),
            "reward_optimizer": self.discriminator_optimizer.state_dict(),
            "num_timesteps": int(ppo.num_timesteps),
            "observation_stats": None
            if self.observation_norm is None
            else _running_stats(self.observation_norm.obs_rms),
            "return_stats": None if self.reward_norm is None else _running_stats(self.reward_norm.ret_rms),
            "env_generators": self.venv.generator_states(),
            "expert_batches": self.expert.state_dict(),
            "numpy_global": numpy_global_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        ppo = self.ppo
        ppo.policy.load_state_dict(state["policy"])
        ppo.policy.optimizer.load_state_dict(state["policy_optimizer"])
        self.gail.reward_train.load_state_dict(state["reward_net"])
        self.discriminator_optimizer.load_state_dict(state["reward_optimizer"])
        ppo.num_timesteps = int(state["num_timesteps"])
        if self.observation_norm is not None:
            _load_running_stats(self.observation_norm.obs_rms, state["observation_stats"])
        if self.reward_norm is not None:
            _load_running_stats(self.reward_norm.ret_rms, state["return_stats"])
        self.venv.set_generator_states(state["env_generators"])
        self.expert.load_state_dict(state["expert_batches"])
        set_numpy_global_state(state["numpy_global"])


__all__ = ["ExpertBatches", "Gail"]
