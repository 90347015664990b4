"""Batched episodes of the tasks: ``N`` episodes of one task that advance in lockstep, as array operations.

Every environment of :mod:`vigor.envs` runs on one of these (the gymnasium environment with ``N = 1``, the
vector environment with ``N`` episodes), so the single and the batched environment compute the same
observations from the same code. An episode is ``T = task.num_steps`` steps long; the ``T`` actions build
the planned trajectory ``[T, dof]`` position by position, and the observation after each step is computed
by the task's own descriptors of the trajectory so far. Nothing here imports gymnasium.

Shapes: ``N`` episodes, ``T`` steps, ``dof`` coordinates of the planned trajectory, ``c`` context
dimensions, ``F`` observation entries of one frame, ``A`` action entries.

**Reachers** (:class:`ReacherEpisodes`): an action is the joint-angle increment of one step,
``q_t = q_{t-1} + a_t`` with ``q_{-1}`` the task's start configuration (``task.promp.start_position``), so a
ProMP trajectory, whose first position lies a little off the start, is reproduced exactly by its finite
differences. One frame is::

    [descriptors of the current step (task.descriptors of q_{-1}, q_0..q_{t-1}, last step), t / T,
     (target 1, target 2) one-hot of the highest target reached so far (option target_encoding),
     q_{t-1} and the context (option joint_state)]

where ``t`` counts the steps done. The descriptors are those of the path *from the start configuration*
``q_{-1}``, so their action terms sit at the step they refer to, as in the paper's code: the velocity term
of the frame after step ``t >= 1`` is the one of action ``a_{t-1} = q_{t-1} - q_{t-2}`` (the first step's
included), the acceleration term from the second step on the change ``a_{t-1} - a_{t-2}``; the frame
after reset describes the start configuration alone (for the ``geometric`` descriptors: its distances to
both targets and zero velocity and acceleration terms). The target encoding is the paper's code's too:
once the end effector has entered a target's sphere (radius ``task.target_radius``) the target counts as
reached for the rest of the episode, and the one-hot marks the highest-numbered target reached (all zero
before any).

The paper's observation is the first two parts (appendix B.2); it does not show the arm's configuration,
so two states with the same distances and speeds look alike. ``joint_state`` makes the observation a
Markov state (for experiments and for the behaviour test of BC(S)), not the paper's setting.

**Box Pusher** (:class:`BoxPusherEpisodes`): the action of step 0 is the rod's planned start relative to
the box's start centre, later actions are planned rod velocities, both in the task's descriptor unit
(0.1 m, 0.1 m/s): ``p_0 = BOX_START + 0.1 a_0`` and ``p_t = p_{t-1} + 0.1 a_t dt`` with ``dt`` the knot
spacing. The two kinds of action see two copies of the descriptor features (the doubled input)::

    [19 features, non-zero only in the frame of step 0 | the 19 features in every later frame | t / T]

The features of step 0 are those of a rod at the start box's centre (constant distances to the start box,
the target box as seen from its start); later frames hold the task's planned-path descriptors at the
newest knot. With ``online`` the features are the task's ``online`` variant, relative to the box pose of a
simulation of the planned prefix (the prefix held at its last knot up to ``T`` knots, since a plan always
spans the push's duration; the simulation's spline between knots looks one knot ahead, so a prefix's
simulated box can differ slightly from the full plan's). At the end of an episode the whole planned path
is simulated once (``task.simulate``, the accuracy-checked physics) for the metrics and the final pose.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch

from vigor.tasks import get_task
from vigor.tasks.base import Task
from vigor.tasks.box_pusher.scene import BOX_START
from vigor.tasks.box_pusher.task import DESCRIPTOR_UNIT, KNOT_SPACING, BoxPusher, pose_metrics
from vigor.tasks.panda_reacher.task import PandaReacher
from vigor.tasks.planar_reacher.task import PlanarReacher
from vigor.tasks.two_target import TwoTargetReacher

#: The built-in tasks' bounds of the action space (``Task.action_bound``: rad per step for the reachers,
#: descriptor units for the Box Pusher).
ACTION_BOUNDS = {task.name: task.action_bound for task in (PlanarReacher, PandaReacher, BoxPusher)}


class Episodes(ABC):
    """``N`` episodes of one task that start together and advance one step per :meth:`step`.

    Attributes:
        task: the task (its descriptors, metrics and physics).
        num_envs: ``N``.
        num_steps: ``T``, steps per episode.
        positions: ``[N, T, dof]`` the planned trajectories; the first ``t`` positions are set.
        contexts: ``[N, c]`` the episodes' contexts.
        t: steps done in the current episodes.
        reward_metric: the metric whose negative is the reward of the last step (the task's first
            headline metric, a distance: 0 when solved).
    """

    observation_size: int
    action_size: int

    def __init__(self, task: Task, num_envs: int, action_bound: float) -> None:
        if num_envs < 1:
            raise ValueError(f"need at least one episode, got num_envs={num_envs}")
        if not task.headline_metrics:
            raise ValueError(f"{task.name} names no headline metric, which the reward needs")
        self.task = task
        self.num_envs = num_envs
        self.num_steps = task.num_steps
        self.action_bound = float(action_bound)
        self.reward_metric = task.headline_metrics[0]
        self.positions = np.zeros((num_envs, self.num_steps, task.promp.num_dof))
        self.contexts = np.zeros((num_envs, task.context_dim))
        self.t = 0

    @property
    def done(self) -> bool:
        """Whether the current episodes have taken all ``T`` steps."""
        return self.t == self.num_steps

    def reset(self, contexts: np.ndarray) -> np.ndarray:
        """Start ``N`` episodes in ``contexts [N, c]``; returns the first frames ``[N, F]`` (float64)."""
        contexts = np.array(contexts, dtype=np.float64, ndmin=2)
        if contexts.shape != self.contexts.shape:
            raise ValueError(
                f"contexts must have shape {list(self.contexts.shape)}, got {list(contexts.shape)}"
            )
        self.task.validate_contexts(contexts)
        self.contexts = contexts
        self.positions = np.zeros_like(self.positions)
        self.t = 0
        return self._start_frame()

    def step(self, actions: np.ndarray) -> np.ndarray:
        """Apply ``actions [N, A]`` to every episode; returns the new frames ``[N, F]`` (float64)."""
        if self.done:
            raise RuntimeError("the episodes are over: reset first")
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, self.action_size)
        self.positions[:, self.t] = self._next_position(actions)
        self.t += 1
        return self._frame()

    def outcome(self) -> dict[str, np.ndarray]:
        """What the finished episodes achieved: the task's metrics, each ``[N]``, under ``metrics/<name>``,
        and ``trajectory [N, T, dof]`` (subclasses add their own entries)."""
        if not self.done:
            raise RuntimeError(f"the episodes are at step {self.t} of {self.num_steps}")
        metrics = self._metrics()
        values = {f"metrics/{name}": value.detach().cpu().numpy() for name, value in metrics.items()}
        return {**values, "trajectory": self.positions.copy(), **self._extras()}

    def rewards(self, outcome: dict[str, np.ndarray] | None) -> np.ndarray:
        """Rewards ``[N]`` of the step just taken: 0, and minus the task's distance metric at the end."""
        if outcome is None:
            return np.zeros(self.num_envs)
        return 0.0 - outcome[f"metrics/{self.reward_metric}"]  # 0.0, not -0.0, when solved

    def _time(self) -> np.ndarray:
        return np.full((self.num_envs, 1), self.t / self.num_steps)

    @abstractmethod
    def actions_of(self, trajectories: np.ndarray) -> np.ndarray:
        """The actions ``[M, T, A]`` that build planned trajectories ``[M, T, dof]`` (the inverse of
        stepping: finite differences)."""

    @abstractmethod
    def _next_position(self, actions: np.ndarray) -> np.ndarray:
        """``[N, dof]`` the position of step ``t`` given the actions ``[N, A]``."""

    @abstractmethod
    def action_to(self, positions: np.ndarray) -> np.ndarray:
        """The actions ``[N, A]`` that make ``positions [N, dof]`` the position of step ``t`` (the inverse
        of :meth:`_next_position`: a tracking expert's action from wherever the episodes are now)."""

    @abstractmethod
    def _start_frame(self) -> np.ndarray:
        """``[N, F]`` the frame after reset."""

    @abstractmethod
    def _frame(self) -> np.ndarray:
        """``[N, F]`` the frame after ``t >= 1`` steps."""

    def _metrics(self) -> dict[str, torch.Tensor]:
        return self.task.metrics(self.positions, self.contexts)

    def _extras(self) -> dict[str, np.ndarray]:
        return {}


class ReacherEpisodes(Episodes):
    """Episodes of a joint-space task (the planar and the Panda reacher); module docstring for the frame.

    Args:
        task: the task; ``target_encoding`` needs a :class:`~vigor.tasks.two_target.TwoTargetReacher`.
        num_envs: ``N``.
        target_encoding: append the one-hot ``(target 1, target 2)`` of the highest target whose sphere
            (radius ``task.target_radius``) the end effector has entered so far (zeros before any).
        action_bound: the bound of the increments (rad per step).
        joint_state: append the joint configuration ``q_{t-1}`` (the start configuration after reset) and
            the context to every frame.
    """

    def __init__(
        self,
        task: Task,
        num_envs: int,
        target_encoding: bool = False,
        action_bound: float = 1.0,
        joint_state: bool = False,
    ):
        super().__init__(task, num_envs, action_bound)
        if target_encoding and not isinstance(task, TwoTargetReacher):
            raise ValueError(f"target_encoding needs a two-target reacher, not {task.name}")
        self.target_encoding = target_encoding
        self.joint_state = joint_state
        self.start = task.promp.start_position
        self.action_size = task.promp.num_dof
        state_size = self.action_size + task.context_dim if joint_state else 0
        self.observation_size = task.num_features + 1 + (2 if target_encoding else 0) + state_size
        self.reached = np.zeros((num_envs, 2), dtype=bool)  # [N, target]: entered at some step so far

    def actions_of(self, trajectories: np.ndarray) -> np.ndarray:
        trajectories = np.asarray(trajectories, dtype=np.float64)
        start = np.broadcast_to(self.start, (*trajectories.shape[:-2], 1, self.start.shape[0]))
        return np.diff(np.concatenate((start, trajectories), axis=-2), axis=-2)

    def _next_position(self, actions: np.ndarray) -> np.ndarray:
        previous = self.positions[:, self.t - 1] if self.t else self.start
        return previous + actions

    def action_to(self, positions: np.ndarray) -> np.ndarray:
        previous = self.positions[:, self.t - 1] if self.t else self.start
        return np.asarray(positions, dtype=np.float64) - previous

    def _start_frame(self) -> np.ndarray:
        self.reached = np.zeros_like(self.reached)
        return self._observe(np.tile(self.start, (self.num_envs, 1, 1)))

    def _frame(self) -> np.ndarray:
        start = np.tile(self.start, (self.num_envs, 1, 1))
        return self._observe(np.concatenate((start, self.positions[:, : self.t]), axis=1))

    def _observe(self, path: np.ndarray) -> np.ndarray:
        """The frame ``[N, F]`` of the paths from the start configuration ``[N, t + 1, dof]`` at their last
        step."""
        descriptors = self.task.descriptors(path, self.contexts)[:, -1].detach().cpu().numpy()
        parts = [descriptors, self._time()]
        if self.target_encoding:
            distances = self.task.target_distances(path[:, -1:], self.contexts)[:, 0].detach().cpu().numpy()
            self.reached |= distances <= self.task.target_radius  # [N, 2]
            highest = np.where(self.reached[:, 1], 1, np.where(self.reached[:, 0], 0, -1))
            parts.append(np.eye(2)[highest] * (highest >= 0)[:, None])
        if self.joint_state:
            parts += [path[:, -1], self.contexts]
        return np.concatenate(parts, axis=1)


class BoxPusherEpisodes(Episodes):
    """Episodes of the Box Pusher; module docstring for the actions and the doubled frame.

    Args:
        task: the Box Pusher (its ``stage`` or ``panda`` executor simulates the planned paths).
        num_envs: ``N``.
        online: features relative to the simulated box pose of the planned prefix (one simulation of
            ``N`` paths per step) instead of the start box.
        action_bound: the bound of the actions (descriptor units: 0.1 m and 0.1 m/s).
    """

    action_size = 2

    def __init__(self, task: BoxPusher, num_envs: int, online: bool = False, action_bound: float = 10.0):
        super().__init__(task, num_envs, action_bound)
        if not isinstance(task, BoxPusher):
            raise ValueError(f"BoxPusherEpisodes needs the Box Pusher task, not {task.name}")
        self.online = online
        self.planned = BoxPusher("geometric", mode=task.mode)
        self.current = BoxPusher("online", mode=task.mode) if online else None
        self.start = np.asarray(BOX_START[:2], dtype=np.float64)
        self.num_features = self.planned.num_features
        self.observation_size = 2 * self.num_features + 1
        self.final_box_pose = np.zeros((num_envs, 3))

    def actions_of(self, trajectories: np.ndarray) -> np.ndarray:
        paths = np.asarray(trajectories, dtype=np.float64)
        first = (paths[..., :1, :] - self.start) / DESCRIPTOR_UNIT
        later = np.diff(paths, axis=-2) / (DESCRIPTOR_UNIT * KNOT_SPACING)
        return np.concatenate((first, later), axis=-2)

    def _next_position(self, actions: np.ndarray) -> np.ndarray:
        if self.t == 0:
            return self.start + DESCRIPTOR_UNIT * actions
        return self.positions[:, self.t - 1] + (DESCRIPTOR_UNIT * KNOT_SPACING) * actions

    def action_to(self, positions: np.ndarray) -> np.ndarray:
        positions = np.asarray(positions, dtype=np.float64)
        if self.t == 0:
            return (positions - self.start) / DESCRIPTOR_UNIT
        return (positions - self.positions[:, self.t - 1]) / (DESCRIPTOR_UNIT * KNOT_SPACING)

    def _start_frame(self) -> np.ndarray:
        at_centre = np.tile(self.start, (self.num_envs, 1, 1))
        features = self.planned.descriptors(at_centre, self.contexts)[:, 0].detach().cpu().numpy()
        return np.concatenate((features, np.zeros_like(features), self._time()), axis=1)

    def _frame(self) -> np.ndarray:
        so_far = self.positions[:, : self.t]
        if self.current is None:
            features = self.planned.descriptors(so_far, self.contexts)[:, -1]
        else:
            held = np.repeat(so_far[:, -1:], self.num_steps - self.t, axis=1)
            prefix = np.concatenate((so_far, held), axis=1)  # [N, T, 2]
            features = self.current.descriptors(prefix, self.contexts)[:, self.t - 1]
        features = features.detach().cpu().numpy()
        return np.concatenate((np.zeros_like(features), features, self._time()), axis=1)

    def _metrics(self) -> dict[str, torch.Tensor]:
        # what task.metrics computes, from one simulation that also gives the final pose
        result = self.task.simulate(self.positions)
        self.final_box_pose = result.final_pose.copy()
        return pose_metrics(torch.as_tensor(result.final_pose), self.contexts)

    def _extras(self) -> dict[str, np.ndarray]:
        return {"final_box_pose": self.final_box_pose.copy()}


def make_episodes(
    task: str | Task,
    num_envs: int,
    *,
    descriptor: str | None = None,
    target_encoding: bool = False,
    online: bool = False,
    action_bound: float | None = None,
    joint_state: bool = False,
) -> Episodes:
    """The episodes of ``task``.

    Args:
        task: a task name (``planar-reacher``, ``panda-reacher``, ``box-pusher`` or another registered
            joint-space task) or a task object, whose descriptor variant is then the observation's.
        num_envs: ``N``.
        descriptor: the reachers' descriptor variant of the observation (default ``geometric``, or the
            task object's own).
        target_encoding: reachers: append the one-hot of the target reached last.
        online: Box Pusher: features relative to the simulated box (its ``online`` descriptors).
        joint_state: reachers: append the joint configuration and the context (not the paper's).
        action_bound: bound of the action space (default: the task's ``action_bound``).
    """
    name = task if isinstance(task, str) else task.name
    if not isinstance(task, str) and descriptor not in (None, task.descriptor):
        raise ValueError(f"descriptor={descriptor!r} differs from the given task's {task.descriptor!r}")
    if name == BoxPusher.name:
        if descriptor not in (None, "geometric", "online") or target_encoding or joint_state:
            raise ValueError("the Box Pusher takes online=True for its online descriptors, no other option")
        box = get_task(name) if isinstance(task, str) else task
        online = online or box.descriptor == "online" or descriptor == "online"
        bound = box.action_bound if action_bound is None else action_bound
        return BoxPusherEpisodes(box, num_envs, online=online, action_bound=bound)
    if online:
        raise ValueError(f"online is a Box Pusher option, not one of {name}")
    task = get_task(name, descriptor or "geometric") if isinstance(task, str) else task
    bound = task.action_bound if action_bound is None else action_bound
    return ReacherEpisodes(
        task, num_envs, target_encoding=target_encoding, action_bound=bound, joint_state=joint_state
    )
