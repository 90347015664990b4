"""What every environment of :mod:`vigor.envs` adds to the batched episodes (:mod:`.episodes`): contexts
drawn per episode, frame stacking, the observations' dtype, the rewards and the info of a finished
episode. The gymnasium environment runs an :class:`EnvBatch` of one episode, the vector environment one of
``N``; nothing here imports gymnasium.

**Rewards**: 0 at every step but the last, and minus the task's distance metric at the last
(``distance_to_boundary`` of the reachers, 0 once both targets are reached; ``distance_to_target`` of the
Box Pusher, in m). A sparse reward, because the tasks define success on the whole trajectory (target 1 at
any step, target 2 at the end; the box's pose after the push); the imitation methods ignore it, and it
keeps the environments honest benchmarks for reinforcement learning.

**Frame stacking** (1-5 frames): the observation is the last ``k`` frames, oldest first, flattened; after
reset the slots before the first frame hold zeros, as Stable-Baselines3's ``VecFrameStack`` pads them (the
paper's code stacked its frames with it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vigor.envs.episodes import Episodes, make_episodes
from vigor.tasks.base import Task

#: Contexts drawn per call of the task's sampler; see :func:`draw_context`.
CONTEXT_BLOCK = 6
MAX_FRAMES = 5


def draw_context(task: Task, rng: np.random.Generator, contexts: np.ndarray | None = None) -> np.ndarray:
    """One context ``[c]``: uniformly one of ``contexts [n, c]`` when given, else one of a block of
    :data:`CONTEXT_BLOCK` draws of ``task.sample_contexts``, chosen uniformly. A task may stratify its
    draws by their index (the Box Pusher balances every block of 6), so the first draw alone would always
    come from the first stratum; one of a balanced block chosen uniformly is a draw from the marginal."""
    if contexts is not None:
        return np.array(contexts[rng.integers(len(contexts))], dtype=np.float64)
    block = task.sample_contexts(CONTEXT_BLOCK, rng)
    return np.array(block[rng.integers(CONTEXT_BLOCK)], dtype=np.float64)


def real_numbers(values: Any, what: str) -> np.ndarray:
    """``values`` as a float64 array; ``ValueError`` naming ``what`` unless they are real numbers (integers
    or floats; not booleans, text, complex numbers or Python objects, which a float conversion would take,
    truncate or fail on with a ``TypeError``)."""
    array = np.asarray(values)
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be real numbers, got dtype {array.dtype}")
    return array.astype(np.float64)


class FrameStack:
    """The last ``num_frames`` frames of ``N`` episodes, ``[N, num_frames, F]``, oldest first."""

    def __init__(self, num_frames: int, num_envs: int, frame_size: int) -> None:
        if (
            isinstance(num_frames, bool)
            or not isinstance(num_frames, (int, np.integer))
            or not 1 <= num_frames <= MAX_FRAMES
        ):
            raise ValueError(f"frame_stack must be a whole number from 1 to {MAX_FRAMES}, got {num_frames!r}")
        self.frames = np.zeros((num_envs, num_frames, frame_size))

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Zeros in every slot but the last, which gets the first frames ``[N, F]``; returns the observations
        ``[N, k F]``."""
        self.frames[:] = 0.0
        self.frames[:, -1] = frame
        return self.observation()

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Drop the oldest frame, append ``frame [N, F]``; returns the observations ``[N, k F]``."""
        self.frames[:, :-1] = self.frames[:, 1:]
        self.frames[:, -1] = frame
        return self.observation()

    def observation(self) -> np.ndarray:
        return self.frames.reshape(self.frames.shape[0], -1).copy()


class EnvBatch:
    """``N`` episodes with frame stacking, observations in ``dtype``, rewards and end-of-episode infos.

    Args:
        task: a task name or task object (:func:`~vigor.envs.episodes.make_episodes`).
        num_envs: ``N``.
        frame_stack: frames per observation (1-5).
        dtype: ``float32`` or ``float64``, of observations and actions (the dynamics run in float64).
        contexts: ``[n, c]`` contexts to draw from (default: the task's sampler).
        normalize_actions: actions in ``[-1, 1]``, scaled by the episodes' action bound before they are
            applied (Stable-Baselines3 recommends normalised action spaces); else in the task's units.
        options: the episodes' options (``descriptor``, ``target_encoding``, ``joint_state``, ``online``,
            ``action_bound``).
    """

    def __init__(
        self,
        task: str | Task,
        num_envs: int,
        *,
        frame_stack: int = 1,
        dtype: Any = np.float32,
        contexts: np.ndarray | None = None,
        normalize_actions: bool = False,
        **options: Any,
    ) -> None:
        self.episodes: Episodes = make_episodes(task, num_envs, **options)
        self.task = self.episodes.task
        self.frames = FrameStack(frame_stack, num_envs, self.episodes.observation_size)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        if contexts is not None:
            contexts = np.array(real_numbers(contexts, "contexts"), ndmin=2)
            self.task.validate_contexts(contexts)
        self.contexts = contexts
        self.num_envs = num_envs
        self.observation_size = frame_stack * self.episodes.observation_size
        self.action_size = self.episodes.action_size
        #: task units per action unit, and the bound of the action space in action units
        self.action_scale = self.episodes.action_bound if normalize_actions else 1.0
        self.action_bound = 1.0 if normalize_actions else self.episodes.action_bound

    def actions_of(self, trajectories: np.ndarray) -> np.ndarray:
        """The actions ``[M, T, A]`` (float64, action units) that build trajectories ``[M, T, dof]``."""
        return self.episodes.actions_of(trajectories) / self.action_scale

    def action_to(self, positions: np.ndarray) -> np.ndarray:
        """The actions ``[N, A]`` (float64, action units) that move every episode to ``positions [N, dof]``
        at the next step, from wherever it is now."""
        return self.episodes.action_to(positions) / self.action_scale

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """A context ``[c]`` for a new episode (:func:`draw_context`)."""
        return draw_context(self.task, rng, self.contexts)

    def reset(self, contexts: np.ndarray) -> np.ndarray:
        """Start episodes in ``contexts [N, c]``; returns the observations ``[N, k F]``."""
        return self.frames.reset(self.episodes.reset(contexts)).astype(self.dtype)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, list[dict[str, Any]]]:
        """Advance every episode by ``actions [N, A]``.

        Returns:
            ``(observations [N, k F], rewards [N] float64, done, infos)``: ``done`` when the episodes have
            ended (all together); ``infos`` one dict per episode, empty before the end and
            :meth:`episode_info` at the end.
        """
        actions = self.checked_actions(actions) * self.action_scale
        observations = self.frames.push(self.episodes.step(actions)).astype(self.dtype)
        done = self.episodes.done
        outcome = self.episodes.outcome() if done else None
        rewards = self.episodes.rewards(outcome)
        if outcome is None:
            return observations, rewards, False, [{} for _ in range(self.num_envs)]
        return observations, rewards, True, [self.episode_info(outcome, i) for i in range(self.num_envs)]

    def checked_actions(self, actions: Any) -> np.ndarray:
        """``actions`` as float64 in action units, clipped to the action space's bound (as SB3 clips its
        policies' actions; so any finite action gives finite observations). ``ValueError`` for actions
        that are not ``[N, A]``, not real numbers or not finite (one check over the whole batch): an
        array of another shape with as many values would otherwise spread them over the episodes."""
        array = real_numbers(actions, "actions")
        if array.shape != (self.num_envs, self.action_size):
            raise ValueError(
                f"actions must have shape [{self.num_envs}, {self.action_size}] (one action per episode), "
                f"got {list(array.shape)}"
            )
        if not np.isfinite(array).all():
            raise ValueError("actions contain NaN or infinite values")
        return np.clip(array, -self.action_bound, self.action_bound)

    def episode_info(self, outcome: dict[str, np.ndarray], index: int) -> dict[str, Any]:
        """The info of finished episode ``index``: ``metrics`` (the task's metrics, floats), ``is_success``
        (what Stable-Baselines3's evaluation counts), ``context [c]``, ``trajectory [T, dof]`` (the planned
        trajectory) and the task's extras (Box Pusher: ``final_box_pose [3]``)."""
        metrics = {
            key.removeprefix("metrics/"): float(value[index])
            for key, value in outcome.items()
            if key.startswith("metrics/")
        }
        extras = {
            key: value[index].copy() for key, value in outcome.items() if not key.startswith("metrics/")
        }
        return {
            "metrics": metrics,
            "is_success": bool(metrics["success_rate"] > 0.5),
            "context": self.episodes.contexts[index].copy(),
            **extras,
        }
