"""What the state-action baselines (BC(S), BC-GMM(S), GAIL) share: their environment's options, the
deferred import of :mod:`vigor.envs`, closed-loop evaluation, imitation's logger and plain RNG states.

:mod:`vigor.envs` needs the ``baselines`` extra (gymnasium, Stable-Baselines3), which the core of vigor
never imports: :func:`envs` imports it when a state-action method first needs it (the one allowed
function-level import of a project module), so ``vigor --help`` and every other method run without it.

Closed-loop evaluation (:func:`evaluate_closed_loop`): at every train and test context, for every policy
component ``k``, episodes in one batched environment, each acting with component ``k`` throughout
(BC-GMM(S): one fixed component per trajectory; BC(S) and GAIL have one), clipped to the action space as
SB3 does. Both ways the paper's code evaluated run side by side (:func:`evaluate_splits_closed_loop`):
the component's **mean action** (SB3's ``deterministic=True``; one episode per component, since every
episode would be the same) and ``samples_per_component`` episodes with actions **sampled** from its
Gaussian. The method's ``actions`` setting picks the headline (``success_rate`` ...); the other mode is
reported beside it with a suffix (``success_rate_sampled`` or ``success_rate_mean_action``). The noise
comes from the evaluation generator of ``(seed, iteration)``, so evaluation never changes training.
Shapes: ``C`` contexts, ``K`` components, ``S`` samples, ``T`` steps, ``P`` end-effector coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch

from vigor.demos.split import ExperimentData
from vigor.errors import UserError
from vigor.evaluation import PolicyEvaluation, evaluation_generator, split_row
from vigor.settings import ActionChoice, EnvConfig, TaskFacts, check_env_options
from vigor.tasks.base import Task

#: The suffix of each evaluation mode when it is not the headline (``success_rate_sampled``, ...).
MODE_SUFFIX: dict[str, str] = {"sample": "sampled", "mean": "mean_action"}


def envs() -> ModuleType:
    """:mod:`vigor.envs`, imported on first use (one line naming the extra when it is missing)."""
    try:
        import vigor.envs as module  # the baselines extra: deferred so the core never imports it
    except ImportError as error:
        raise UserError(
            f"the state-action baselines need the baselines extra (pip install 'vigor[baselines]'): {error}"
        ) from None
    return module


def env_options(env: EnvConfig, task: Task) -> dict[str, Any]:
    """The environment keyword arguments of ``env`` on ``task`` (actions normalised to ``[-1, 1]``): the
    frame stack and the options the task's environment takes (``Task.env_options``)."""
    check_env_options(env, TaskFacts.of(task, None))
    options: dict[str, Any] = {"frame_stack": env.frame_stack, "normalize_actions": True}
    options.update({option: getattr(env, option) for option in task.env_options})
    return options


def evaluate_closed_loop(
    task: Task,
    policy: Any,
    contexts: np.ndarray,
    num_samples: int,
    generator: torch.Generator,
    options: dict[str, Any],
    actions: ActionChoice = "sample",
    observe: Callable[[np.ndarray], np.ndarray] | None = None,
) -> PolicyEvaluation:
    """Roll out an SB3 policy component-wise at ``contexts [C, c]`` (module docstring): ``num_samples``
    episodes per component with sampled actions, one with mean actions.

    Args:
        policy: an SB3 ``ActorCriticPolicy`` (a :class:`~vigor.envs.MixturePolicy` evaluates per component).
        options: the environment's settings (:func:`env_options`).
        observe: maps the environment's observations to the policy's input (GAIL's observation
            normalisation); the identity when ``None``.
    """
    module = envs()
    C = len(contexts)
    K = getattr(policy, "num_components", 1)
    S = num_samples if actions == "sample" else 1
    batch = module.EnvBatch(task, C * K * S, **options)
    component = torch.as_tensor(np.tile(np.repeat(np.arange(K), S), C))
    rows = torch.arange(C * K * S)
    observation = batch.reset(np.repeat(np.asarray(contexts, dtype=np.float64), K * S, axis=0))
    infos: list[dict[str, Any]] = []
    with torch.no_grad():
        for _ in range(batch.episodes.num_steps):
            inputs = observation if observe is None else observe(observation)
            means, stds = module.component_gaussians(policy, torch.as_tensor(inputs))
            action = means[rows, component]
            if actions == "sample":
                action = action + stds[rows, component] * torch.randn(action.shape, generator=generator)
            bound = batch.action_bound
            observation, _, _, infos = batch.step(action.clamp(-bound, bound).double().numpy())
    metrics = {
        name: np.array([info["metrics"][name] for info in infos]).reshape(C, K, S).mean(-1)
        for name in infos[0]["metrics"]
    }
    trajectories = torch.as_tensor(np.stack([info["trajectory"] for info in infos]))
    paths = task.end_effector_path(trajectories).reshape(C, K, S, task.num_steps, -1).numpy()
    return PolicyEvaluation(metrics, paths.mean(axis=2), paths)


def evaluate_splits_closed_loop(
    task: Task,
    policy: Any,
    data: ExperimentData,
    num_samples: int,
    seed: int,
    iteration: int,
    options: dict[str, Any],
    actions: ActionChoice = "sample",
    observe: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[dict[str, float], dict[str, PolicyEvaluation]]:
    """The ``metrics.csv`` columns and the evaluation of the train and test splits (as
    :func:`vigor.evaluation.evaluate_splits`, in closed loop), in both action modes: ``actions`` is the
    headline, the other its variant (:data:`MODE_SUFFIX`)."""
    generator = evaluation_generator(seed, iteration)
    other: ActionChoice = "mean" if actions == "sample" else "sample"
    row: dict[str, float] = {}
    splits = {}
    for split, contexts in (("train", data.train_contexts), ("test", data.test_contexts)):
        headline, variant = (
            evaluate_closed_loop(task, policy, contexts, num_samples, generator, options, mode, observe)
            for mode in (actions, other)
        )
        headline.variants[MODE_SUFFIX[other]] = variant
        splits[split] = headline
        row.update(split_row(split, task, headline))
    return row, splits


#: Resident memory of the libraries a state-action method loads at setup, after the estimate is taken
#: (gymnasium, Stable-Baselines3, imitation: 137 MiB measured on Linux with torch 2.13), rounded up.
LIBRARY_BYTES = 160 << 20


def estimated_observation_size(task: Task) -> int:
    """The observation size the memory estimates assume: every step's descriptors (the longest frame
    stack), the joint state and the target encoding, at least the environment's for any options."""
    return task.num_steps * task.num_features + task.promp.num_dof + 2


def state_action_bytes(task: Task, data: ExperimentData, transitions_per_demo: int, parameters: int) -> int:
    """Estimated working memory of a state-action method: its libraries, the networks' ``parameters``
    with their gradients and Adam's two moments (float32, 4 copies) and, while a checkpoint is written,
    one serialised copy of parameters and moments (the file's content, built in place), and the
    transitions of every demonstration of ``data`` (float32 observations and actions, twice:
    imitation's arrays and torch's copy). Measured against peaks in benchmarks/memory_estimate.py."""
    demos = data.expert_trajectories.shape[0] * data.expert_trajectories.shape[1]
    step = estimated_observation_size(task) + task.promp.num_dof
    transitions = demos * transitions_per_demo * step * 4 * 2
    return LIBRARY_BYTES + (4 + 3) * 4 * parameters + transitions


def closed_loop_bytes(task: Task, data: ExperimentData, num_samples: int, width: int, components: int) -> int:
    """Working memory of :func:`evaluate_closed_loop` on the larger split: its ``E = C K S`` episodes run
    in one batch, each with the policy's float32 activations (two hidden layers' outputs of ``width``
    alive at once, every component's mean and std, the input), the environment's float64 arrays (the
    observation and the stacked frames, the joint trajectory and its copy in the episode's info) and the
    end-effector paths of all episodes at once (float64; the forward kinematics holds about four copies of
    every joint's point per step). A BC-GMM(S) of 64 components evaluates 38,400 episodes at once: 1.3
    GiB of these at width 2048, measured in benchmarks/memory_estimate.py."""
    contexts = max(len(data.train_contexts), len(data.test_contexts))
    episodes = contexts * components * num_samples
    observation, dof, steps = estimated_observation_size(task), task.promp.num_dof, task.num_steps
    coordinates = task.end_effector_path(torch.zeros(1, steps, dof, dtype=torch.float64)).shape[-1]
    policy = 4 * (2 * width + 2 * components * dof + observation)
    environment = 8 * (2 * observation + 2 * steps * dof)
    kinematics = 4 * 8 * steps * (dof + 1) * coordinates
    return episodes * (policy + environment + kinematics)


def mlp_parameters(inputs: int, layers: int, width: int, outputs: int) -> int:
    """Weights and biases of an MLP of ``layers`` hidden layers of ``width``."""
    sizes = [inputs, *([width] * layers), outputs]
    return sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def imitation_logger(folder: Path | None) -> Any:
    """imitation's logger writing CSV into ``folder`` (None: writes nothing; imitation's own default is a
    folder in the system's temp directory)."""
    from imitation.util import logger  # the baselines extra
    from stable_baselines3.common.logger import Logger

    if folder is None:
        return logger.HierarchicalLogger(Logger(None, []), format_strs=())
    return logger.configure(folder, format_strs=["csv"])


def numpy_global_state() -> list[Any]:
    """NumPy's legacy global generator (SB3 and imitation shuffle with it) as plain values."""
    name, keys, position, has_gauss, cached = np.random.get_state()  # noqa: NPY002 - what SB3 uses
    return [name, keys.tolist(), int(position), int(has_gauss), float(cached)]


def set_numpy_global_state(state: list[Any]) -> None:
    name, keys, position, has_gauss, cached = state
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), position, has_gauss, cached))  # noqa: NPY002
