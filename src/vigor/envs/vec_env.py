"""``N`` episodes of a task as one Stable-Baselines3 ``VecEnv``: every step advances all episodes with one
array operation per stage (actions to positions, the task's descriptors, frame stacking), so PPO's
millions of steps pay Python per batch, not per environment.

All episodes have the task's fixed length ``T`` and start together, so they end together: the step that
ends them returns ``dones`` all true, each ``info`` with the finished episode's metrics and its
``terminal_observation``, and the observations of the next episodes, which start at once (Stable-Baselines3's
convention). Episode ``i`` draws its contexts with its own generator, seeded ``seed + i``, so it sees the
contexts of a single :class:`~vigor.envs.gym_env.VigorEnv` reset with ``seed + i``; ``set_options`` with
``{"context": [c]}`` (one dict, or one per episode) fixes the contexts of the next ``reset()``.

There is one batched environment, not ``N`` objects: ``get_attr``, ``set_attr`` and ``env_method`` act on
it once and return its answer for every index.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from vigor.envs.batch import EnvBatch, real_numbers
from vigor.tasks.base import Task


class VigorVecEnv(VecEnv):
    """``num_envs`` episodes of ``task`` in lockstep.

    Args:
        task: a task name or task object (:func:`~vigor.envs.episodes.make_episodes`).
        num_envs: ``N``.
        seed: episode ``i`` draws its contexts from a generator seeded ``seed + i`` (None: fresh entropy).
        frame_stack, contexts, dtype, options: as :class:`~vigor.envs.gym_env.VigorEnv`.
    """

    def __init__(
        self,
        task: str | Task = "planar-reacher",
        num_envs: int = 8,
        *,
        seed: int | None = None,
        frame_stack: int = 1,
        contexts: np.ndarray | None = None,
        dtype: Any = np.float32,
        **options: Any,
    ) -> None:
        self.batch = EnvBatch(
            task, num_envs, frame_stack=frame_stack, dtype=dtype, contexts=contexts, **options
        )
        self.task = self.batch.task
        self.render_mode = None
        bound = self.batch.action_bound
        action_space = spaces.Box(-bound, bound, (self.batch.action_size,), self.batch.dtype)
        observation_space = spaces.Box(-np.inf, np.inf, (self.batch.observation_size,), self.batch.dtype)
        super().__init__(num_envs, observation_space, action_space)
        self._generators = [self._generator(None if seed is None else seed + i) for i in range(num_envs)]
        self._actions: np.ndarray | None = None

    @staticmethod
    def _generator(seed: int | None) -> np.random.Generator:
        return seeding.np_random(seed)[0]

    def reset(self) -> VecEnvObs:
        """Start all episodes (with the seeds of ``seed()`` and the contexts of ``set_options`` if given);
        returns the observations ``[N, k F]``."""
        for i, seed in enumerate(self._seeds):
            if seed is not None:
                self._generators[i] = self._generator(seed)
        requested = [options.get("context") for options in self._options]
        self._reset_seeds()
        self._reset_options()
        return self._start(requested)

    def _start(self, requested: Sequence[np.ndarray | None]) -> np.ndarray:
        # one context per episode at each start (every T steps), then one batched reset
        contexts = np.stack(
            [
                self.batch.draw(generator) if context is None else real_numbers(context, "contexts")
                for generator, context in zip(self._generators, requested, strict=True)
            ]
        )
        observations = self.batch.reset(contexts)
        self.reset_infos = [{"context": context.copy()} for context in contexts]
        return observations

    def generator_states(self) -> list[dict[str, Any]]:
        """The episodes' context generators, as plain values (for checkpoints)."""
        return [generator.bit_generator.state for generator in self._generators]

    def set_generator_states(self, states: Sequence[dict[str, Any]]) -> None:
        """Restore :meth:`generator_states`; seeds given to ``seed()`` but not yet used by a reset are
        dropped, so the next reset continues these generators."""
        if len(states) != self.num_envs:
            raise ValueError(f"need {self.num_envs} generator states, got {len(states)}")
        for generator, state in zip(self._generators, states, strict=True):
            generator.bit_generator.state = state
        self._reset_seeds()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_async must come before step_wait")
        observations, rewards, done, infos = self.batch.step(self._actions)
        self._actions = None
        if done:
            for info, observation in zip(infos, observations, strict=True):
                info["terminal_observation"] = observation
                info["TimeLimit.truncated"] = False
            observations = self._start([None] * self.num_envs)
        return observations, rewards.astype(np.float32), np.full(self.num_envs, done), infos

    def close(self) -> None:
        """Nothing to release."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
