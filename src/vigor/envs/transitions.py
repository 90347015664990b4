"""Expert transitions: demonstrations replayed through the environments.

A demonstration's actions are the finite differences of its planned trajectory (the ProMP rollout of its
weights, or the demonstrated trajectory itself with ``data.demonstrations=raw``, as the run's split gives
them); stepping the environment with them rebuilds the trajectory and yields the observations. The result
is plain arrays; :meth:`ExpertTransitions.to_imitation` turns it into ``imitation``'s ``Transitions`` (the
only place that needs ``imitation``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vigor.config import Config
from vigor.demos.dataset import DemoDataset
from vigor.demos.split import ExperimentData, split_data
from vigor.envs.batch import EnvBatch
from vigor.errors import UserError
from vigor.tasks.base import Task


@dataclass
class ExpertTransitions:
    """``M`` replayed episodes of ``T`` steps as ``M T`` transitions, episode-major.

    Attributes:
        obs: ``[M T, k F]`` the observation before each action; next_obs: ``[M T, k F]`` the one after.
        acts: ``[M T, A]`` the actions.
        dones: ``[M T]`` true at the last step of each episode.
        episodes: ``[M T]`` the episode index of each transition (with noisy replays, replay ``r`` of
            demonstration ``m`` is episode ``r M0 + m``, ``M0`` demonstrations; replay 0 is the clean one).
        contexts: ``[M, c]`` the episodes' contexts.
        metrics: the task's metrics of the replayed episodes, each ``[M]``.
        trajectories: ``[M, T, dof]`` the planned trajectories the replay built.
        extras: the task's further outcomes, each ``[M, ...]`` (Box Pusher: ``final_box_pose``).
    """

    obs: np.ndarray
    acts: np.ndarray
    next_obs: np.ndarray
    dones: np.ndarray
    episodes: np.ndarray
    contexts: np.ndarray
    metrics: dict[str, np.ndarray]
    trajectories: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.acts)

    def to_imitation(self) -> Any:
        """The transitions as ``imitation.data.types.Transitions`` (what ``imitation``'s BC and GAIL take;
        needs the ``baselines`` extra)."""
        from imitation.data import types  # optional dependency: only this conversion needs it

        return types.Transitions(
            obs=self.obs,
            acts=self.acts,
            infos=np.array([{} for _ in range(len(self))]),
            next_obs=self.next_obs,
            dones=self.dones,
        )


def replay_transitions(
    task: str | Task,
    trajectories: np.ndarray,
    contexts: np.ndarray,
    *,
    frame_stack: int = 1,
    dtype: Any = np.float32,
    noisy_replays: int = 0,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    **options: Any,
) -> ExpertTransitions:
    """Replay planned trajectories through the environment of ``task``, all in one batch.

    With ``noisy_replays = R > 0`` (noise injection, DART: Laskey et al., CoRL 2017) every trajectory is
    also replayed ``R`` times by a tracking expert whose executed actions carry Gaussian noise of std
    ``noise_std`` (action units), while the recorded action is the expert's: the one that takes the
    episode from where the noise left it back to the planned position of the step (``EnvBatch.action_to``).
    The transitions then also cover the states next to the demonstrations, labelled with the correction a
    policy needs there. The clean replay comes first (the same trajectories up to rounding).

    Args:
        task: a task name or task object (:func:`~vigor.envs.episodes.make_episodes`).
        trajectories: ``[M, T, dof]`` planned trajectories.
        contexts: ``[M, c]`` their contexts.
        frame_stack, dtype, options: the environment's settings (:class:`~vigor.envs.gym_env.VigorEnv`).
        noisy_replays, noise_std: ``R`` noisy replays per trajectory and their noise.
        rng: the noise's generator (needed when ``R > 0``).

    Returns:
        The ``(1 + R) M T`` transitions (replay-major, then episode-major) with the replayed episodes'
        metrics; ``trajectories`` and the metrics are those of the episodes as executed.
    """
    trajectories = np.asarray(trajectories, dtype=np.float64)
    contexts = np.array(contexts, dtype=np.float64, ndmin=2)
    if len(contexts) != len(trajectories):
        raise ValueError(f"{len(trajectories)} trajectories but {len(contexts)} contexts")
    if noisy_replays < 0 or noise_std < 0:
        raise ValueError(f"noisy_replays and noise_std must be >= 0, got {noisy_replays} and {noise_std}")
    if noisy_replays and rng is None:
        raise ValueError("noisy replays need a generator (rng)")
    plans = np.tile(trajectories, (1 + noisy_replays, 1, 1))
    contexts = np.tile(contexts, (1 + noisy_replays, 1))
    num_episodes = len(plans)
    batch = EnvBatch(task, num_episodes, frame_stack=frame_stack, dtype=dtype, **options)
    T = batch.episodes.num_steps
    observations = [batch.reset(contexts)]
    infos: list[dict[str, Any]] = []
    if noisy_replays:
        noise = noise_std * rng.standard_normal((num_episodes, T, batch.action_size))
        noise[: len(trajectories)] = 0.0  # the clean replay
    else:
        planned = _within_bound(batch.actions_of(plans), batch)  # [M, T, A]: the demos' own differences
    bound = batch.action_bound
    steps = []
    for t in range(T):
        if noisy_replays:  # the tracking expert's action from where the noise left each episode
            expert = np.clip(batch.action_to(plans[:, t]), -bound, bound)
            executed = np.clip(expert + noise[:, t], -bound, bound)
        else:
            expert = executed = planned[:, t]
        observation, _, _, infos = batch.step(executed)
        observations.append(observation)
        steps.append(expert)
    actions = np.stack(steps, axis=1)  # [M', T, A]
    stacked = np.stack(observations, axis=1)  # [M', T + 1, k F]
    dones = np.zeros((num_episodes, T), dtype=bool)
    dones[:, -1] = True
    extras = {key: np.stack([info[key] for info in infos]) for key in infos[0] if key == "final_box_pose"}
    return ExpertTransitions(
        obs=stacked[:, :-1].reshape(num_episodes * T, -1),
        acts=actions.astype(batch.dtype).reshape(num_episodes * T, -1),
        next_obs=stacked[:, 1:].reshape(num_episodes * T, -1),
        dones=dones.reshape(-1),
        episodes=np.repeat(np.arange(num_episodes), T),
        contexts=contexts,
        metrics={name: np.array([info["metrics"][name] for info in infos]) for name in infos[0]["metrics"]},
        trajectories=np.stack([info["trajectory"] for info in infos]),
        extras=extras,
    )


class BeyondActionBound(UserError):
    """A demonstration step beyond the environment's action bound (:func:`replay_transitions`)."""

    def __init__(self, demo: int, step: int, largest: float, bound: float, task: str, name: str = "") -> None:
        self.demo, self.step, self.largest, self.bound, self.task = demo, step, largest, bound, task
        self.name = name
        super().__init__(
            f"{name or f'demonstration {demo}'} moves {largest:.4g} action units at step {step}, beyond the "
            f"{task} environment's action bound {bound:g} (the task's action_bound): its replay would "
            "execute clipped actions under unclipped labels"
        )

    def __reduce__(self) -> tuple:  # pickled (a process pool's result) with its own arguments
        return type(self), (self.demo, self.step, self.largest, self.bound, self.task, self.name)


def _within_bound(planned: np.ndarray, batch: EnvBatch) -> np.ndarray:
    """The actions ``[M, T, A]`` of the demonstrations, refused when a step exceeds the action space's bound:
    the replay would execute the clipped action (as the environment clips every action) under the
    unclipped label, so the observations would come from another path than the labels'."""
    largest = np.abs(planned).max(initial=0.0)
    if largest > batch.action_bound:
        demo, step, _ = np.unravel_index(np.abs(planned).argmax(), planned.shape)
        raise BeyondActionBound(
            int(demo), int(step), float(largest), batch.action_bound, batch.episodes.task.name
        )
    return planned


def experiment_transitions(task: str | Task, data: ExperimentData, **options: Any) -> ExpertTransitions:
    """The transitions of a run's expert demonstrations (``data.expert_trajectories [Ct, n, T, dof]`` in
    ``data.train_contexts``, context-major), replayed with the environment settings and noise injection
    ``options`` (:func:`replay_transitions`). A step beyond the action bound is one line naming the
    dataset, the context and the demonstration."""
    num_contexts, num_demos = data.expert_trajectories.shape[:2]
    trajectories = data.expert_trajectories.reshape(
        num_contexts * num_demos, *data.expert_trajectories.shape[2:]
    )
    contexts = np.repeat(data.train_contexts, num_demos, axis=0)
    try:
        return replay_transitions(task, trajectories, contexts, **options)
    except BeyondActionBound as error:
        context, index = divmod(error.demo, num_demos)
        name = (
            f"{data.source}: demonstration {data.demo_ids[context, index]} of context "
            f"{data.train_ids[context]}"
        )
        raise BeyondActionBound(
            error.demo, error.step, error.largest, error.bound, error.task, name
        ) from None


def demonstration_transitions(
    config: Config, task: Task, dataset: DemoDataset, source: str, **options: Any
) -> tuple[ExperimentData, ExpertTransitions]:
    """A run's split (:func:`~vigor.demos.split.split_data`: train contexts, their demonstrations as
    ``config.data.demonstrations`` says, test contexts) and the transitions of its demonstrations.

    The environment is built from the task's name with ``options`` (``descriptor``, ``frame_stack``, ...),
    so its observations do not follow the run's descriptor variant unless asked to.
    """
    data = split_data(config, task, dataset, source)
    return data, experiment_transitions(task.name, data, **options)
