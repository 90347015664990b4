"""The gymnasium environments (vigor.envs): registration, both env checkers, contexts through reset
options, frame stacking, the target encoding, the batched vector environment against the single one, and
that the rest of vigor never imports gymnasium."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.logger import Logger

import vigor.envs
from vigor.demos import load_demos
from vigor.envs import ENVIRONMENTS, FrameStack, VigorEnv, VigorVecEnv
from vigor.tasks import get_task

TASK_OPTIONS = [
    ("vigor/PlanarReacher-v0", {}),
    ("vigor/PlanarReacher-v0", {"frame_stack": 3, "target_encoding": True, "dtype": np.float64}),
    ("vigor/PlanarReacher-v0", {"descriptor": "linkwise", "normalize_actions": True}),
    ("vigor/PandaReacher-v0", {}),
    ("vigor/PandaReacher-v0", {"frame_stack": 2, "target_encoding": True}),
    ("vigor/BoxPusher-v0", {}),
    ("vigor/BoxPusher-v0", {"frame_stack": 5, "dtype": np.float64}),
    ("vigor/BoxPusher-v0", {"online": True}),
]


def _demo(task_name: str) -> tuple[np.ndarray, np.ndarray]:
    """One built-in demonstration's planned trajectory ``[T, dof]`` and its context ``[c]``."""
    task = get_task(task_name)
    dataset = load_demos("builtin", task)
    return task.trajectories(dataset.weights[0, :1]).numpy()[0], dataset.demo_contexts[0]


@pytest.mark.parametrize(("env_id", "options"), TASK_OPTIONS)
def test_every_environment_passes_both_env_checkers(env_id, options):
    env = gymnasium.make(env_id, **options)
    with warnings.catch_warnings():
        # both checkers advise bounded observations and [-1, 1] actions: advice, not failures
        warnings.simplefilter("ignore", UserWarning)
        gymnasium_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(VigorEnv(ENVIRONMENTS[env_id][1], **options), warn=False)
    observation, info = env.reset(seed=3)
    assert env.observation_space.contains(observation) and observation.dtype == env.observation_space.dtype
    assert info["context"].shape == (env.unwrapped.task.context_dim,)


def test_make_after_import_and_episode_contract():
    env = gymnasium.make("vigor/PlanarReacher-v0")
    assert isinstance(env.unwrapped, vigor.envs.PlanarReacherEnv)
    env.reset(seed=0)
    steps, terminated, reward = 0, False, None
    while not terminated:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert not truncated
        assert isinstance(reward, float)
        if not terminated:
            assert reward == 0.0 and info == {}
    assert steps == 30
    assert reward == -info["metrics"]["distance_to_boundary"]
    assert set(info) >= {"metrics", "is_success", "context", "trajectory"}
    assert info["trajectory"].shape == (30, 5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(env.action_space.sample())


def test_step_before_reset_and_bad_options_are_refused():
    env = VigorEnv("planar-reacher")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(5, dtype=np.float32))
    with pytest.raises(ValueError, match="context"):
        env.reset(options={"context": np.zeros(3)})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"target": np.zeros(4)})
    for bad in ({"frame_stack": 0}, {"frame_stack": 6}, {"online": True}, {"dtype": np.int64}):
        with pytest.raises(ValueError):
            VigorEnv("planar-reacher", **bad)


def test_context_through_reset_options_and_from_a_given_set():
    task = get_task("planar-reacher")
    context = np.array([0.3, 2.0, 1.0, -2.0])
    env = VigorEnv("planar-reacher", dtype=np.float64)
    observation, info = env.reset(options={"context": context})
    np.testing.assert_array_equal(info["context"], context)
    start = task.promp.start_position[None, None]
    expected = task.descriptors(start, context[None])[0, 0].numpy()  # the start configuration's features
    np.testing.assert_allclose(observation[:4], expected, atol=1e-12)
    assert observation[4] == 0.0  # t / T
    contexts = task.sample_contexts(3, np.random.default_rng(0))
    fixed = VigorEnv("planar-reacher", contexts=contexts)
    drawn = {tuple(fixed.reset(seed=seed)[1]["context"]) for seed in range(20)}
    assert drawn <= {tuple(row) for row in contexts} and len(drawn) > 1
    # the task's sampler otherwise; the Box Pusher's draws cover both sides of its balanced blocks
    box = VigorEnv("box-pusher")
    sides = {np.sign(box.reset(seed=seed)[1]["context"][1]) for seed in range(20)}
    assert sides == {-1.0, 1.0}


@pytest.mark.parametrize("frames", [1, 2, 5])
def test_frame_stacking_keeps_the_last_frames(frames):
    single = VigorEnv("panda-reacher", dtype=np.float64)
    stacked = VigorEnv("panda-reacher", dtype=np.float64, frame_stack=frames)
    assert stacked.observation_space.shape == (frames * single.observation_space.shape[0],)
    context = get_task("panda-reacher").sample_contexts(1, np.random.default_rng(1))[0]
    history = [single.reset(options={"context": context})[0]]
    observation, _ = stacked.reset(options={"context": context})
    # zero padding before the first frame, as SB3's VecFrameStack (the paper's code)
    np.testing.assert_array_equal(observation[-len(history[0]) :], history[0])
    np.testing.assert_array_equal(observation[: -len(history[0])], 0.0)
    rng = np.random.default_rng(2)
    for _ in range(7):
        action = rng.uniform(-0.1, 0.1, 6)
        history.append(single.step(action)[0])
        observation = stacked.step(action)[0]
    padded = [np.zeros_like(history[0])] * frames + history
    np.testing.assert_array_equal(observation, np.concatenate(padded[-frames:]))
    stack = FrameStack(3, 2, 4)
    assert stack.reset(np.ones((2, 4))).shape == (2, 12)


def test_target_encoding_marks_the_highest_target_reached_so_far():
    """The paper's code's encoding: 2-dim one-hot of the highest-numbered target whose sphere the end
    effector has entered at any step so far (sticky), zeros before any; checked on a demonstration and on
    a path that enters target 2, then target 1 again."""
    task = get_task("planar-reacher")
    trajectory, context = _demo("planar-reacher")
    distances = task.target_distances(trajectory[None], context[None])[0].numpy()  # [T, 2]
    inside = distances <= task.target_radius
    back = trajectory.copy()
    second = int(np.flatnonzero(inside[:, 1])[0])
    first = int(np.flatnonzero(inside[:, 0])[0])
    back[second + 1 :] = trajectory[first]  # enters target 2, then returns to target 1 and stays there
    for path in (trajectory, back):
        env = VigorEnv("planar-reacher", target_encoding=True, dtype=np.float64)
        observation, _ = env.reset(options={"context": context})
        encodings = [observation[-2:]]
        for action in env.batch.actions_of(path[None])[0]:
            encodings.append(env.step(action)[0][-2:])
        inside = task.target_distances(path[None], context[None])[0].numpy() <= task.target_radius
        start_inside = (
            task.target_distances(task.promp.start_position[None, None], context[None])[0, 0].numpy()
            <= task.target_radius
        )
        reached = start_inside.copy()
        for t in range(30):
            reached |= inside[t]
            expected = [0.0, 1.0] if reached[1] else [1.0, 0.0] if reached[0] else [0.0, 0.0]
            np.testing.assert_array_equal(encodings[t + 1], expected)
        np.testing.assert_array_equal(encodings[-1], [0.0, 1.0])  # a demonstration visits both targets


@pytest.mark.parametrize("task_name", ["planar-reacher", "panda-reacher"])
def test_action_terms_of_a_frame_belong_to_the_actions_taken(task_name):
    """As in the paper's code: the frame after step t >= 1 has the velocity term of action a_{t-1} (the
    first step's included: the path starts at the start configuration), the acceleration term from step 2
    on the change of the action; reset's frame has both zero. The frame is the task's descriptors of the
    path from the start configuration."""
    task = get_task(task_name)
    trajectory, context = _demo(task_name)
    env = VigorEnv(task_name, dtype=np.float64)
    frames = [env.reset(options={"context": context})[0]]
    actions = env.batch.actions_of(trajectory[None])[0]
    for action in actions:
        frames.append(env.step(action)[0])
    frames = np.stack(frames)  # [T + 1, F + 1]
    path = np.concatenate((task.promp.start_position[None], trajectory))[None]  # [1, T + 1, dof]
    expected = task.descriptors(path, context[None])[0].numpy()  # [T + 1, F]
    np.testing.assert_allclose(frames[:, :-1], expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        frames[:, -1], np.arange(31 if task_name == "planar-reacher" else 51) / task.num_steps
    )
    velocity, acceleration = frames[:, -3], frames[:, -2]
    assert velocity[0] == acceleration[0] == acceleration[1] == 0.0
    assert velocity[1] > 0 and acceleration[2] > 0  # the first action's and the first change's terms
    # the terms grow with the actions' squares: doubling the first action quadruples its velocity term
    twice = VigorEnv(task_name, dtype=np.float64)
    twice.reset(options={"context": context})
    np.testing.assert_allclose(twice.step(2 * actions[0])[0][-3], 4 * velocity[1], rtol=1e-12)


@pytest.mark.parametrize("task_name", ["planar-reacher", "panda-reacher"])
def test_joint_state_observes_the_configuration_and_the_context(task_name):
    trajectory, context = _demo(task_name)
    task = get_task(task_name)
    plain = VigorEnv(task_name, dtype=np.float64)
    env = VigorEnv(task_name, joint_state=True, dtype=np.float64)
    dof = task.promp.num_dof
    assert env.observation_space.shape[0] == plain.observation_space.shape[0] + dof + task.context_dim
    observation, _ = env.reset(options={"context": context})
    first, _ = plain.reset(options={"context": context})
    np.testing.assert_array_equal(
        observation[-dof - task.context_dim : -task.context_dim], task.promp.start_position
    )
    for t, action in enumerate(env.batch.actions_of(trajectory[None])[0]):
        observation = env.step(action)[0]
        first = plain.step(action)[0]
        np.testing.assert_allclose(
            observation[-dof - task.context_dim : -task.context_dim], trajectory[t], atol=1e-12
        )
        np.testing.assert_array_equal(observation[-task.context_dim :], context)
        np.testing.assert_array_equal(observation[: len(first)], first)  # the paper's part is unchanged
    with pytest.raises(ValueError, match="Box Pusher"):
        VigorEnv("box-pusher", joint_state=True)


@pytest.mark.parametrize(
    ("task_name", "options"),
    [("planar-reacher", {}), ("panda-reacher", {"frame_stack": 2, "target_encoding": True})],
)
def test_vector_env_matches_single_envs(task_name, options):
    task = get_task(task_name)
    N = 3
    contexts = task.sample_contexts(N, np.random.default_rng(4))
    vec = VigorVecEnv(task_name, N, seed=10, dtype=np.float64, **options)
    vec.set_options([{"context": context} for context in contexts])
    singles = [VigorEnv(task_name, dtype=np.float64, **options) for _ in range(N)]
    expected = np.stack(
        [env.reset(options={"context": c})[0] for env, c in zip(singles, contexts, strict=True)]
    )
    # equal up to rounding: torch's vectorised kernels round the last bit by batch size
    np.testing.assert_allclose(vec.reset(), expected, rtol=0, atol=1e-12)
    rng = np.random.default_rng(5)
    for t in range(task.num_steps):
        actions = rng.uniform(-0.2, 0.2, (N, task.promp.num_dof))
        observations, rewards, dones, infos = vec.step(actions)
        results = [env.step(a) for env, a in zip(singles, actions, strict=True)]
        last = t == task.num_steps - 1
        assert dones.tolist() == [last] * N and rewards.dtype == np.float32
        np.testing.assert_allclose(rewards, [r[1] for r in results], rtol=1e-6)
        single_observations = np.stack([r[0] for r in results])
        if not last:
            np.testing.assert_allclose(observations, single_observations, rtol=0, atol=1e-12)
            continue
        for info, result in zip(infos, results, strict=True):
            np.testing.assert_allclose(info["terminal_observation"], result[0], rtol=0, atol=1e-12)
            assert info["metrics"] == pytest.approx(result[4]["metrics"], abs=1e-12)
            assert not info["TimeLimit.truncated"]
    # the given contexts drew nothing: the automatic reset makes episode i's first draw, the one of a
    # single env reset with seed 10 + i
    for i, info in enumerate(vec.reset_infos):
        _, first = VigorEnv(task_name, **options).reset(seed=10 + i)
        np.testing.assert_array_equal(info["context"], first["context"])


def test_vector_env_serves_stable_baselines3_ppo():
    vec = VigorVecEnv("planar-reacher", 4, seed=0, normalize_actions=True)
    assert vec.get_attr("render_mode") == [None] * 4 and vec.env_is_wrapped(gymnasium.Wrapper) == [False] * 4
    model = PPO("MlpPolicy", vec, n_steps=30, batch_size=60, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(None, []))  # SB3's default logger makes a folder in the temp directory
    model.learn(total_timesteps=240)
    assert model.num_timesteps == 240


def test_core_of_vigor_never_imports_gymnasium():
    code = (
        "import sys, vigor.cli, vigor.runner, vigor.methods, vigor.tasks, vigor.demos; "
        "assert not {'gymnasium', 'stable_baselines3', 'imitation'} & set(sys.modules), 'imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


TASK_OF = {
    "vigor/PlanarReacher-v0": "planar-reacher",
    "vigor/PandaReacher-v0": "panda-reacher",
    "vigor/BoxPusher-v0": "box-pusher",
}
ENV_IDS = list(TASK_OF)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "bad", [np.nan, np.inf, -np.inf, "object", "text"], ids=["nan", "inf", "-inf", "object", "text"]
)
def test_step_refuses_non_finite_and_non_numeric_actions(env_id, bad):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    size = env.action_space.shape[0]
    if bad == "object":
        action = np.array([object()] * size, dtype=object)
    elif bad == "text":
        action = np.array(["0.1"] * size)
    else:
        action = np.full(size, bad)
    with pytest.raises(ValueError, match="real numbers|NaN or infinite"):
        env.step(action)
    vec = VigorVecEnv(TASK_OF[env_id], 2, seed=0)
    vec.reset()
    actions = np.zeros((2, size))
    actions[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        vec.step(actions)  # one bad episode of the batch is enough


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_refuses_actions_of_another_shape(env_id):
    """An action array of another shape with the right number of values would spread them over the
    episodes (a transposed [A, N] batch, a flat one): refused, naming the shape expected."""
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    size = env.action_space.shape[0]
    for shape in ((size, 1), (1, size), (size + 1,), ()):
        with pytest.raises(
            ValueError, match=rf"an action has shape \[{size}\], got \[{', '.join(map(str, shape))}\]"
        ):
            env.step(np.zeros(shape))
    vec = VigorVecEnv(TASK_OF[env_id], 2, seed=0)
    vec.reset()
    transposed = [(size, 2)] if size != 2 else []  # the Box Pusher's actions are 2-d: [A, N] is [N, A]
    for shape in (*transposed, (2 * size,), (2, size, 1), (1, size)):
        with pytest.raises(ValueError, match=rf"actions must have shape \[2, {size}\]"):
            vec.step(np.zeros(shape))
    with pytest.raises(ValueError, match="frame_stack must be a whole number"):
        VigorVecEnv(TASK_OF[env_id], 2, frame_stack=2.5)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("value", [1e300, -1e300], ids=["1e300", "-1e300"])
def test_huge_finite_actions_keep_observations_finite(env_id, value):
    """1e300 made the Box Pusher's observations non-finite (issue 24): actions are clipped to the action
    space, every observation, reward and metric of the episode stays finite."""
    env = gymnasium.make(env_id, dtype=np.float64)
    observation, _ = env.reset(seed=0)
    terminated = False
    while not terminated:
        observation, reward, terminated, _, info = env.step(np.full(env.action_space.shape[0], value))
        assert np.isfinite(observation).all() and np.isfinite(reward)
    assert all(np.isfinite(v) for v in info["metrics"].values())


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_refuses_contexts_outside_the_tasks_bounds(env_id):
    env = gymnasium.make(env_id)
    context = env.reset(seed=0)[1]["context"]
    for value in (1e300, np.nan):
        far = context.copy()
        far[0] = value
        with pytest.raises(ValueError, match="outside|NaN"):
            env.reset(options={"context": far})


#: contexts that are no real numbers (found by tests/test_fuzz.py: the dicts and Python complex numbers were a
#: TypeError, a complex array lost its imaginary part in silence, text and booleans were converted)
NOT_REAL = {
    "dicts": lambda c: [{}] * c, "a dict": lambda c: {}, "a complex number": lambda c: 0j,
    "complex": lambda c: np.zeros(c) + 1j, "objects": lambda c: np.array([object()] * c),
    "text": lambda c: ["0.1"] * c, "booleans": lambda c: np.zeros(c, dtype=bool),
}  # fmt: skip


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("bad", list(NOT_REAL))
def test_reset_refuses_contexts_that_are_not_real_numbers(env_id, bad):
    env = gymnasium.make(env_id)
    context = NOT_REAL[bad](env.unwrapped.task.context_dim)
    with pytest.raises(ValueError, match="contexts must be real numbers"):
        env.reset(options={"context": context})
    vec = VigorVecEnv(TASK_OF[env_id], 2, seed=0)
    vec.set_options([{}, {"context": context}])
    with pytest.raises(ValueError, match="contexts must be real numbers"):
        vec.reset()


@pytest.mark.parametrize(("env_id", "examples"), [(ENV_IDS[0], 25), (ENV_IDS[1], 15), (ENV_IDS[2], 6)])
def test_observations_stay_finite_for_any_finite_actions(env_id, examples):
    """Random and adversarial finite actions (huge, tiny, signed zeros, extremes of float64): every
    observation and reward is finite (actions are clipped to the action space, as SB3 clips)."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    env = gymnasium.make(env_id, dtype=np.float64)
    size = env.action_space.shape[0]
    steps = env.unwrapped.task.num_steps
    finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
    episode = st.lists(st.lists(finite, min_size=size, max_size=size), min_size=steps, max_size=steps)

    @settings(max_examples=examples, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(actions=episode, seed=st.integers(0, 2**16))
    def check(actions, seed):
        observation, _ = env.reset(seed=seed)
        assert np.isfinite(observation).all()
        for action in actions:
            observation, reward, terminated, truncated, info = env.step(np.array(action))
            assert np.isfinite(observation).all() and np.isfinite(reward)
        assert terminated and all(np.isfinite(v) for v in info["metrics"].values())

    check()
