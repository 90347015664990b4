"""The tasks as gymnasium environments (one episode at a time; :mod:`.vec_env` runs many as one array).

``VigorEnv(task, ...)`` is the environment of any task; :class:`PlanarReacherEnv`, :class:`PandaReacherEnv`
and :class:`BoxPusherEnv` are the registered ones (``vigor/PlanarReacher-v0`` ...). Actions, observations
and rewards are those of :mod:`.episodes` and :mod:`.batch`. An episode ends after ``T`` steps with
``terminated=True`` (the time ``t / T`` is part of every observation, so the end is a state of the
environment, not a time limit); its last ``info`` holds the task's metrics.

The context of an episode is ``reset(options={"context": [c]})``, or drawn from the constructor's
``contexts [n, c]``, or from the task's sampler, with the environment's generator (``reset(seed=...)``).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from vigor.envs.batch import EnvBatch, real_numbers
from vigor.tasks.base import Task


class VigorEnv(gymnasium.Env):
    """A task as a gymnasium environment.

    Args:
        task: a task name or task object (:func:`~vigor.envs.episodes.make_episodes`).
        frame_stack: frames per observation (1-5).
        contexts: ``[n, c]`` contexts to draw episodes from (default: the task's sampler).
        dtype: ``float32`` (default) or ``float64``, of observations and actions.
        render_mode: only ``None`` (the tasks' figures draw trajectories, see ``info["trajectory"]``).
        options: ``descriptor``, ``target_encoding`` and ``joint_state`` (reachers), ``online`` (Box Pusher),
            ``action_bound``, ``normalize_actions`` (:class:`~vigor.envs.batch.EnvBatch`).

    Spaces: actions ``Box(-bound, bound, [A])``, observations ``Box(-inf, inf, [k F])``.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        task: str | Task = "planar-reacher",
        *,
        frame_stack: int = 1,
        contexts: np.ndarray | None = None,
        dtype: Any = np.float32,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"no render modes; got render_mode={render_mode!r}")
        self.render_mode = render_mode
        self.batch = EnvBatch(task, 1, frame_stack=frame_stack, dtype=dtype, contexts=contexts, **options)
        self.task = self.batch.task
        bound = self.batch.action_bound
        self.action_space = spaces.Box(-bound, bound, (self.batch.action_size,), self.batch.dtype)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.batch.observation_size,), self.batch.dtype)
        self._running = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options={"context": [c]}`` chooses its context. Returns ``(observation,
        {"context": [c]})``."""
        super().reset(seed=seed)
        options = dict(options or {})
        context = options.pop("context", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; the only one is 'context'")
        if context is None:
            context = self.batch.draw(self.np_random)
        context = real_numbers(context, "contexts")
        if context.shape != (self.task.context_dim,):
            raise ValueError(f"a context has shape [{self.task.context_dim}], got {list(context.shape)}")
        observation = self.batch.reset(context[None])[0]
        self._running = True
        return observation, {"context": context.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One step; returns ``(observation, reward, terminated, truncated=False, info)``."""
        if not self._running:
            raise RuntimeError("reset the environment before stepping it (and after an episode ends)")
        action = np.asarray(action)
        if action.shape != (self.batch.action_size,):
            raise ValueError(f"an action has shape [{self.batch.action_size}], got {list(action.shape)}")
        observations, rewards, done, infos = self.batch.step(action[None])
        self._running = not done
        return observations[0], float(rewards[0]), done, False, infos[0]


class PlanarReacherEnv(VigorEnv):
    """``vigor/PlanarReacher-v0``: the 5-link planar reacher, 30 steps (options of :class:`VigorEnv`)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("planar-reacher", **kwargs)


class PandaReacherEnv(VigorEnv):
    """``vigor/PandaReacher-v0``: the Panda reacher (joints 1-6), 50 steps (options of :class:`VigorEnv`)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("panda-reacher", **kwargs)


class BoxPusherEnv(VigorEnv):
    """``vigor/BoxPusher-v0``: the Box Pusher, 50 knots of a planned rod path, simulated at the end
    (options of :class:`VigorEnv`, ``online=True`` for the online descriptors)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("box-pusher", **kwargs)
