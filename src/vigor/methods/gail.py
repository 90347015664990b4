"""GAIL (paper appendix E.2, Table 8): imitation's ``adversarial.gail.GAIL`` with a ``BasicRewardNet``
discriminator and a Stable-Baselines3 ``PPO`` generator on the batched vector environment.

One iteration of the shared driver is one GAIL round: a PPO rollout of ``gail.n_steps`` steps in each of
``gail.num_envs`` episodes in lockstep (with PPO's update on it), then ``gail.discriminator_updates``
discriminator steps on ``gail.discriminator_batch_size`` expert and as many generator transitions. The
generator's reward is imitation's GAIL reward from the discriminator's logits; the environment's own
reward is never used. The expert transitions are the demonstrations replayed through the environment
(:func:`vigor.envs.experiment_transitions`, actions normalised to ``[-1, 1]``); the generator's episodes
start at the train contexts (``gail.contexts: train``, where the expert data is) or at contexts drawn
from the task (``sampled``).

Checkpoints hold everything a round depends on, so ``--resume`` continues a killed run bit-identically:
the PPO policy and its Adam state, the reward net (with its running input normalisation) and its Adam
state, the counters, the in-flight episodes (a round of 2048 steps ends mid-episode), PPO's last
observations, the expert minibatch sampler and NumPy's global generator (PPO's minibatch shuffles and
imitation's replay-buffer draws use it; torch's is the driver's). Expert minibatches are drawn without
replacement from a fresh shuffle per pass (as imitation's data loader), by a sampler whose state is plain.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
import torch

from vigor.config import Config, Range
from vigor.evaluation import PolicyEvaluation
from vigor.methods.driver import Method, RunClock
from vigor.methods.state_action import (
    ActionChoice,
    EnvConfig,
    env_options,
    envs,
    evaluate_splits_closed_loop,
    imitation_logger,
    numpy_global_state,
    set_numpy_global_state,
)
from vigor.runs import RunDirectory
from vigor.runtime import PhaseTimer, seed_everything
from vigor.tasks.base import Task

Width = Annotated[int, Range(1, 65_536)]
Rate = Annotated[float, Range(0.0, 10.0, low_open=True)]


@dataclass
class GailConfig:
    """GAIL's generator (PPO) and discriminator (imitation's ``BasicRewardNet``)."""

    total_timesteps: Annotated[int, Range(1, 10**10)] = 1_000_000  #: environment steps of the generator
    n_steps: Annotated[int, Range(1, 1_000_000)] = 2048  #: PPO rollout length per environment
    num_envs: Annotated[int, Range(1, 4096)] = 8  #: episodes in lockstep
    policy_layers: Annotated[int, Range(0, 64)] = 2
    policy_width: Width = 32
    policy_batch_size: Annotated[int, Range(1, 10**8)] = 128
    policy_epochs: Annotated[int, Range(1, 1000)] = 10
    policy_learning_rate: Rate = 3e-4
    discriminator_layers: Annotated[int, Range(0, 64)] = 2
    discriminator_width: Width = 32
    discriminator_batch_size: Annotated[int, Range(1, 10**8)] = 128
    discriminator_learning_rate: Rate = 3e-4
    discriminator_updates: Annotated[int, Range(1, 10_000)] = 4  #: discriminator steps per round
    contexts: Literal["train", "sampled"] = "train"  #: where the generator's episodes start
    actions: ActionChoice = "sample"  #: evaluation: draw actions from the policy, or take its mean


class ExpertBatches:
    """Endless expert minibatches (imitation's ``TransitionMapping``): each pass over the ``M``
    transitions in a fresh random order, ``batch_size`` at a time, the last incomplete batch dropped."""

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

    def __iter__(self) -> ExpertBatches:
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        if self.position + self.batch_size > len(self.order):
            self.order, self.position = self.rng.permutation(len(self.arrays["obs"])), 0
        index = self.order[self.position : self.position + self.batch_size]
        self.position += self.batch_size
        return {key: value[index] for key, value in self.arrays.items()}

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state, "order": self.order.tolist(), "position": self.position}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.order = np.asarray(state["order"], dtype=np.int64)
        self.position = int(state["position"])


class Gail(Method):
    """GAIL with a PPO generator (module docstring)."""

    name = "gail"
    sections = {"gail": GailConfig, "env": EnvConfig}
    progress_unit = "time-steps"

    @classmethod
    def check_config(cls, config: Config, task: Task) -> None:
        env_options(config.env, task)

    @property
    def round_steps(self) -> int:
        return self.config.gail.n_steps * self.config.gail.num_envs

    @property
    def num_iterations(self) -> int:
        return max(1, self.config.gail.total_timesteps // self.round_steps)

    def progress(self, iteration: int) -> tuple[int, int]:
        return iteration * self.round_steps, self.num_iterations * self.round_steps

    def setup(self) -> None:
        from imitation.algorithms.adversarial.gail import GAIL
        from imitation.rewards.reward_nets import BasicRewardNet
        from imitation.util.networks import RunningNorm
        from stable_baselines3 import PPO

        config, gail = self.config, self.config.gail
        seed_everything(config.seed)
        np.random.seed(config.seed)  # noqa: NPY002 - SB3 and imitation draw from NumPy's global generator
        module = envs()
        self.options = env_options(config.env, self.task)
        self.transitions = module.experiment_transitions(self.task, self.data, **self.options)
        contexts = self.data.train_contexts if gail.contexts == "train" else None
        self.venv = module.VigorVecEnv(
            self.task, gail.num_envs, seed=config.seed, contexts=contexts, **self.options
        )
        self.ppo = PPO(
            "MlpPolicy", self.venv, learning_rate=gail.policy_learning_rate, n_steps=gail.n_steps,
            batch_size=gail.policy_batch_size, n_epochs=gail.policy_epochs,
            policy_kwargs={"net_arch": {"pi": [gail.policy_width] * gail.policy_layers,
                                        "vf": [gail.policy_width] * gail.policy_layers}},
            seed=config.seed, device="cpu", verbose=0,
        )  # fmt: skip
        reward_net = BasicRewardNet(
            self.venv.observation_space, self.venv.action_space, normalize_input_layer=RunningNorm,
            hid_sizes=(gail.discriminator_width,) * gail.discriminator_layers,
        )  # fmt: skip
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Monitor.*")  # episode statistics come from info
            self.gail = GAIL(
                demonstrations=self.transitions.to_imitation(), demo_batch_size=gail.discriminator_batch_size,
                venv=self.venv, gen_algo=self.ppo, reward_net=reward_net,
                n_disc_updates_per_round=gail.discriminator_updates,
                disc_opt_kwargs={"lr": gail.discriminator_learning_rate},
                custom_logger=imitation_logger(None), allow_variable_horizon=False,
            )  # fmt: skip
        self.expert = ExpertBatches(self.transitions, gail.discriminator_batch_size, config.seed)
        self.gail._endless_expert_iterator = self.expert

    def prepare(self, run: RunDirectory, checkpoint: dict | None, clock: RunClock, save: Any) -> None:
        """Send imitation's (and PPO's) logger into the run directory, one folder per start of the run."""
        start = 0 if checkpoint is None else int(checkpoint.get("iteration", 0))
        self.gail.logger = imitation_logger(run.path / "imitation" / f"from-iteration-{start}")

    def update(self, iteration: int, timer: PhaseTimer) -> dict[str, float]:
        from imitation.util import networks

        gail = self.gail
        with timer("generator"):
            gail.train_gen(gail.gen_train_timesteps)
        stats = []
        with timer("discriminator"), networks.training(gail.reward_train):
            for _ in range(gail.n_disc_updates_per_round):
                stats.append(gail.train_disc())
        gail.logger.dump(gail._global_step)
        row = {"gail/timesteps": float(self.ppo.num_timesteps)}
        for key in ("disc_loss", "disc_acc", "disc_acc_expert", "disc_acc_gen"):
            row[f"gail/{key}"] = float(np.mean([s[key] for s in stats]))
        return row

    def evaluate(self, iteration: int) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
        config = self.config
        return evaluate_splits_closed_loop(
            self.task, self.ppo.policy, self.data, config.evaluation.samples_per_component,
            config.seed, iteration, self.options, config.gail.actions,
        )  # fmt: skip

    def discriminator_accuracy(self, expert: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> float:
        """The fraction of ``expert`` and ``other`` transitions (``obs``, ``acts``, ``next_obs``, ``dones``,
        each ``[M, ...]``) the discriminator classifies right (expert: logit > 0)."""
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
        ppo, gail, venv = self.ppo, self.gail, self.venv
        episodes = venv.batch.episodes
        return {
            "policy": ppo.policy.state_dict(),
            "policy_optimizer": ppo.policy.optimizer.state_dict(),
            "reward_net": gail._reward_net.state_dict(),
            "reward_optimizer": gail._disc_opt.state_dict(),
            "counters": {
                "num_timesteps": ppo.num_timesteps,
                "n_updates": ppo._n_updates,
                "episode_num": ppo._episode_num,
                "global_step": gail._global_step,
                "disc_step": gail._disc_step,
            },  # fmt: skip
            "last_obs": None if ppo._last_obs is None else torch.as_tensor(ppo._last_obs).clone(),
            "last_episode_starts": None
            if ppo._last_episode_starts is None
            else torch.as_tensor(ppo._last_episode_starts).clone(),
            "episodes": {
                key: torch.as_tensor(value).clone()
                for key, value in vars(episodes).items()
                if isinstance(value, np.ndarray)
            },
            "episode_step": episodes.t,
            "frames": torch.as_tensor(venv.batch.frames.frames).clone(),
            "env_generators": [generator.bit_generator.state for generator in venv._generators],
            "buffer_timesteps": torch.as_tensor(gail.venv_buffering._timesteps).clone()
            if gail.venv_buffering._timesteps is not None
            else None,
            "cumulative_reward": torch.as_tensor(gail.venv_wrapped._cumulative_rew).clone(),
            "expert_batches": self.expert.state_dict(),
            "numpy_global": numpy_global_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        ppo, gail = self.ppo, self.gail
        ppo.policy.load_state_dict(state["policy"])
        ppo.policy.optimizer.load_state_dict(state["policy_optimizer"])
        gail._reward_net.load_state_dict(state["reward_net"])
        gail._disc_opt.load_state_dict(state["reward_optimizer"])
        counters = state["counters"]
        ppo.num_timesteps, ppo._n_updates = int(counters["num_timesteps"]), int(counters["n_updates"])
        ppo._episode_num = int(counters["episode_num"])
        gail._global_step, gail._disc_step = int(counters["global_step"]), int(counters["disc_step"])
        self.expert.load_state_dict(state["expert_batches"])
        set_numpy_global_state(state["numpy_global"])
        if state["last_obs"] is not None:
            self._restore_episodes(state)

    def _restore_episodes(self, state: dict[str, Any]) -> None:
        """The in-flight episodes, and the wrappers' and PPO's view of them, as if never interrupted."""
        from imitation.data import rollout

        ppo, gail, venv = self.ppo, self.gail, self.venv
        episodes = venv.batch.episodes
        for key, value in state["episodes"].items():
            setattr(episodes, key, value.numpy().copy())
        episodes.t = int(state["episode_step"])
        venv.batch.frames.frames = state["frames"].numpy().copy()
        for generator, generator_state in zip(venv._generators, state["env_generators"], strict=True):
            generator.bit_generator.state = generator_state
        venv._reset_seeds()
        observations = state["last_obs"].numpy().copy()
        ppo._last_obs = observations
        ppo._last_episode_starts = state["last_episode_starts"].numpy().copy()
        buffering = gail.venv_buffering
        buffering._init_reset = True
        buffering._traj_accum = rollout.TrajectoryAccumulator()
        for i, observation in enumerate(observations):
            buffering._traj_accum.add_step({"obs": observation}, key=i)
        buffering._timesteps = state["buffer_timesteps"].numpy().copy()
        gail.venv_wrapped._old_obs = observations.copy()
        gail.venv_wrapped._cumulative_rew = state["cumulative_reward"].numpy().copy()


__all__ = ["ExpertBatches", "Gail", "GailConfig"]
