"""Expert transitions (vigor.envs.transitions) and the oracle of the environments: replaying a
demonstration's finite differences rebuilds its planned trajectory and the task's descriptors of it (from
the start configuration), and
the Box Pusher's final box pose is the task's own simulation of the planned path."""

from __future__ import annotations

import dataclasses
import pickle
import re

import numpy as np
import pytest
import torch
from imitation.algorithms import bc
from imitation.data import types

from vigor.config import Config, DataConfig
from vigor.demos import load_demos
from vigor.demos.split import split_data
from vigor.envs import (
    EnvBatch,
    VigorEnv,
    demonstration_transitions,
    experiment_transitions,
    replay_transitions,
)
from vigor.errors import UserError
from vigor.methods.state_action import imitation_logger
from vigor.runner import prepare, resolve_config
from vigor.tasks import get_task


def _demonstrations(task_name: str, contexts: int, source: str = "promp"):
    """``(task, trajectories [M, T, dof], contexts [M, c])`` of the first built-in demonstration contexts:
    the ProMP rollouts of the weights, or the demonstrated trajectories (``raw``)."""
    task = get_task(task_name)
    dataset = load_demos("builtin", task)
    weights = dataset.weights[:contexts]
    if source == "promp":
        trajectories = task.trajectories(weights.reshape(-1, weights.shape[-1])).numpy()
    else:
        trajectories = dataset.trajectories[:contexts].reshape(-1, *dataset.trajectories.shape[2:])
    return task, trajectories, np.repeat(dataset.demo_contexts[:contexts], weights.shape[1], axis=0)


@pytest.mark.parametrize("source", ["promp", "raw"])
@pytest.mark.parametrize("task_name", ["planar-reacher", "panda-reacher"])
def test_replaying_a_reacher_demonstration_reproduces_its_trajectory_and_descriptors(task_name, source):
    task, trajectories, contexts = _demonstrations(task_name, 2, source)
    replay = replay_transitions(task_name, trajectories, contexts, dtype=np.float64)
    M, T, dof = trajectories.shape
    F = task.num_features
    assert len(replay) == M * T and replay.acts.shape == (M * T, dof)
    np.testing.assert_allclose(replay.trajectories, trajectories, rtol=0, atol=1e-9)
    after = replay.next_obs.reshape(M, T, -1)
    # the descriptors of the path from the start configuration (the paper's code's observation timing)
    start = np.broadcast_to(task.promp.start_position, (M, 1, dof))
    from_start = task.descriptors(np.concatenate((start, trajectories), axis=1), contexts).numpy()
    np.testing.assert_allclose(after[..., :F], from_start[:, 1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(after[..., F], np.broadcast_to(np.arange(1, T + 1) / T, (M, T)))
    np.testing.assert_array_equal(replay.obs.reshape(M, T, -1)[:, 1:], after[:, :-1])
    for name, value in task.metrics(trajectories, contexts).items():
        np.testing.assert_allclose(replay.metrics[name], value.numpy(), rtol=0, atol=1e-9)
    assert replay.metrics["success_rate"].all()  # the built-in experts solve their contexts
    assert replay.dones.reshape(M, T)[:, -1].all() and replay.dones.sum() == M
    bound = VigorEnv(task_name).action_space.high[0]
    assert np.abs(replay.acts).max() < bound


def test_a_demonstration_faster_than_the_action_bound_is_refused_not_clipped():
    """A step beyond the action space would be executed clipped (the environment clips every action)
    under its unclipped label: refused in one line; a task with a larger ``action_bound`` replays it."""
    task, trajectories, contexts = _demonstrations("planar-reacher", 1)
    fast = trajectories.copy()
    fast[0, 10:, 2] += 1.5  # one 1.5 rad step of the third joint at step 10
    with pytest.raises(UserError, match=r"demonstration 0 moves 1\.5\d* action units at step 10") as error:
        replay_transitions(task, fast, contexts)
    assert "\n" not in str(error.value)

    class FastPlanarReacher(type(task)):
        action_bound = 2.0

    replay = replay_transitions(FastPlanarReacher(), fast, contexts, dtype=np.float64)
    np.testing.assert_allclose(replay.trajectories, fast, rtol=0, atol=1e-9)  # executed as labelled


def test_a_runs_demonstration_beyond_the_action_bound_is_named_by_file_context_and_index():
    """In a run the flat replay index means nothing to the user: the error names the dataset, the
    context and which of its demonstrations it is."""
    config = resolve_config("planar-reacher", "bc-s")
    _, data = prepare(config)
    fast = data.expert_trajectories.copy()
    fast[1, 2, 10:, 2] += 1.5
    data = dataclasses.replace(data, expert_trajectories=fast, source="mine.npz")
    expected = f"mine.npz: demonstration {data.demo_ids[1, 2]} of context {data.train_ids[1]} moves 1.5"
    with pytest.raises(UserError, match=re.escape(expected)) as error:
        experiment_transitions("planar-reacher", data)
    assert "\n" not in str(error.value)
    assert str(pickle.loads(pickle.dumps(error.value))) == str(error.value)  # as a process pool sends it


def test_replaying_a_single_env_gives_the_transitions():
    task, trajectories, contexts = _demonstrations("planar-reacher", 1)
    replay = replay_transitions("planar-reacher", trajectories[:1], contexts[:1], frame_stack=2)
    env = VigorEnv("planar-reacher", frame_stack=2)
    observations = [env.reset(options={"context": contexts[0]})[0]]
    for action in replay.acts:
        observation, reward, terminated, _, info = env.step(action)
        observations.append(observation)
    np.testing.assert_allclose(np.stack(observations[:-1]), replay.obs, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.stack(observations[1:]), replay.next_obs, rtol=0, atol=1e-6)
    assert terminated and reward == 0.0 and info["is_success"]  # float32 actions still solve it


def test_box_pusher_replay_simulates_the_planned_path_as_the_task_does():
    task, trajectories, contexts = _demonstrations("box-pusher", 2)
    replay = replay_transitions("box-pusher", trajectories, contexts, dtype=np.float64)
    M, T, _ = trajectories.shape
    np.testing.assert_allclose(replay.trajectories, trajectories, rtol=0, atol=1e-12)
    # the final pose is the task's own simulation of the planned path, bit for bit
    np.testing.assert_array_equal(
        replay.extras["final_box_pose"], task.simulate(replay.trajectories).final_pose
    )
    np.testing.assert_allclose(
        replay.extras["final_box_pose"], task.simulate(trajectories).final_pose, atol=1e-9
    )
    for name, value in task.metrics(replay.trajectories, contexts).items():
        np.testing.assert_array_equal(replay.metrics[name], value.numpy())
    # the doubled input: the first copy only at step 0, the planned-path descriptors in the second copy
    F = task.num_features
    observations = replay.obs.reshape(M, T, -1)
    after = replay.next_obs.reshape(M, T, -1)
    assert np.abs(observations[:, 0, F : 2 * F]).max() == 0 and np.abs(observations[:, 0, :F]).max() > 0
    assert np.abs(observations[:, 1:, :F]).max() == 0
    np.testing.assert_allclose(
        after[..., F : 2 * F], task.descriptors(trajectories, contexts).numpy(), atol=1e-9
    )
    # step 0's action is the start relative to the box centre, later ones velocities, in 0.1 m (per s)
    actions = replay.acts.reshape(M, T, 2)
    np.testing.assert_allclose(0.1 * actions[:, 0], trajectories[:, 0] - [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(0.1 * actions[:, 1:] * 2.5 / 49, np.diff(trajectories, axis=1), atol=1e-12)


def test_box_pusher_online_features_follow_the_simulated_box():
    task, trajectories, contexts = _demonstrations("box-pusher", 1)
    online = get_task("box-pusher", "online")
    replay = replay_transitions("box-pusher", trajectories[:1], contexts[:1], dtype=np.float64, online=True)
    after = replay.next_obs.reshape(1, 50, -1)[..., 19:38]
    full = online.descriptors(trajectories[:1], contexts[:1]).numpy()
    # the last knot sees the whole plan; earlier knots the plan so far, held, within a millimetre
    np.testing.assert_allclose(after[:, -1], full[:, -1], atol=1e-9)
    np.testing.assert_allclose(after, full, atol=0.01)
    assert not np.allclose(after, task.descriptors(trajectories[:1], contexts[:1]).numpy(), atol=1e-3)


@pytest.mark.parametrize("demonstrations", ["promp", "raw"])
def test_demonstration_transitions_replay_the_runs_expert_trajectories(demonstrations):
    task = get_task("planar-reacher")
    dataset = load_demos("builtin", task)
    data_config = DataConfig(num_train_contexts=2, demos_per_context=3, demonstrations=demonstrations)
    config = Config(task="planar-reacher", seed=4, data=data_config)
    data, replay = demonstration_transitions(config, task, dataset, "builtin", dtype=np.float64)
    expected = split_data(config, task, dataset, "builtin")
    np.testing.assert_array_equal(data.train_contexts, expected.train_contexts)
    flat = expected.expert_trajectories.reshape(6, 30, 5)
    np.testing.assert_allclose(replay.trajectories, flat, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(replay.contexts, np.repeat(expected.train_contexts, 3, axis=0))
    if demonstrations == "raw":
        np.testing.assert_array_equal(replay.acts.reshape(6, 30, 5)[:, 0], 0.0)  # raw starts at the start


def test_transitions_feed_imitations_behavioural_cloning():
    _, trajectories, contexts = _demonstrations("planar-reacher", 2)
    replay = replay_transitions("planar-reacher", trajectories, contexts)
    transitions = replay.to_imitation()
    assert isinstance(transitions, types.Transitions) and len(transitions) == len(replay)
    env = VigorEnv("planar-reacher")
    torch.manual_seed(0)
    trainer = bc.BC(
        observation_space=env.observation_space,
        action_space=env.action_space,
        demonstrations=transitions,
        rng=np.random.default_rng(0),
        batch_size=60,
        device="cpu",
        custom_logger=imitation_logger(None),  # imitation's default makes a folder in the temp directory
    )
    trainer.train(n_batches=3)


@pytest.mark.parametrize("task_name", ["planar-reacher", "panda-reacher", "box-pusher"])
def test_noisy_replays_label_the_way_back_to_the_demonstration(task_name):
    """Noise injection (DART): the clean replay comes first and equals the plain one; in the noisy replays
    every recorded action is the one that takes the executed prefix to the plan's next position, and the
    executed actions differ from it by the injected noise."""
    task, trajectories, contexts = _demonstrations(task_name, 1)
    trajectories, contexts = trajectories[:2], contexts[:2]
    M, T, dof = trajectories.shape
    plain = replay_transitions(task_name, trajectories, contexts, dtype=np.float64)
    std, R = 0.05, 3
    noisy = replay_transitions(
        task_name, trajectories, contexts, dtype=np.float64, noisy_replays=R, noise_std=std,
        rng=np.random.default_rng(7),
    )  # fmt: skip
    assert len(noisy) == (1 + R) * M * T and noisy.contexts.shape == ((1 + R) * M, contexts.shape[1])
    np.testing.assert_allclose(noisy.trajectories[:M], plain.trajectories, rtol=0, atol=1e-9)
    np.testing.assert_allclose(noisy.acts[: M * T], plain.acts, rtol=0, atol=1e-9)
    np.testing.assert_allclose(noisy.obs[: M * T], plain.obs, rtol=0, atol=1e-9)
    executed = noisy.trajectories  # [(1 + R) M, T, dof]
    plans = np.tile(trajectories, (1 + R, 1, 1))
    assert np.abs(executed[M:] - plans[M:]).max() > 10 * 1e-9  # the noise moved the episodes
    episodes = EnvBatch(task_name, 1).episodes  # task units, as replay_transitions without normalising
    labels = noisy.acts.reshape((1 + R) * M, T, -1)
    for t in range(T):
        towards_plan = np.concatenate((executed[:, :t], plans[:, t : t + 1]), axis=1)
        np.testing.assert_allclose(labels[:, t], episodes.actions_of(towards_plan)[:, t], rtol=0, atol=1e-9)
    taken = episodes.actions_of(executed)  # the actions executed
    noise = (taken - labels)[M:]
    assert np.abs(noise.mean()) < 4 * std / np.sqrt(noise.size)
    assert 0.8 * std < noise.std() < 1.2 * std
    again = replay_transitions(
        task_name, trajectories, contexts, dtype=np.float64, noisy_replays=R, noise_std=std,
        rng=np.random.default_rng(7),
    )  # fmt: skip
    np.testing.assert_array_equal(again.acts, noisy.acts)
    with pytest.raises(ValueError, match="generator"):
        replay_transitions(task_name, trajectories, contexts, noisy_replays=1, noise_std=std)
