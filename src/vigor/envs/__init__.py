"""Gymnasium environments of the tasks, a batched Stable-Baselines3 vector environment of them, and expert
transitions from demonstrations (for the state-action baselines). Needs the ``baselines`` extra
(gymnasium, Stable-Baselines3; ``imitation`` only for :meth:`ExpertTransitions.to_imitation`); the rest
of ``vigor`` never imports this package.

Importing it registers ``vigor/PlanarReacher-v0``, ``vigor/PandaReacher-v0`` and ``vigor/BoxPusher-v0``
with gymnasium (``gymnasium.make("vigor/PlanarReacher-v0", frame_stack=2)``). The actions, observations
and rewards are described in :mod:`.episodes` and :mod:`.batch`.
"""

from __future__ import annotations

import gymnasium

from vigor.envs.batch import CONTEXT_BLOCK, EnvBatch, FrameStack, draw_context
from vigor.envs.episodes import (
    ACTION_BOUNDS,
    BoxPusherEpisodes,
    Episodes,
    ReacherEpisodes,
    make_episodes,
)
from vigor.envs.gym_env import BoxPusherEnv, PandaReacherEnv, PlanarReacherEnv, VigorEnv
from vigor.envs.policies import MixtureDistribution, MixturePolicy, component_gaussians
from vigor.envs.transitions import (
    ExpertTransitions,
    demonstration_transitions,
    experiment_transitions,
    replay_transitions,
)
from vigor.envs.vec_env import VigorVecEnv

#: Gymnasium id -> (entry point, task name).
ENVIRONMENTS: dict[str, tuple[str, str]] = {
    "vigor/PlanarReacher-v0": ("vigor.envs.gym_env:PlanarReacherEnv", "planar-reacher"),
    "vigor/PandaReacher-v0": ("vigor.envs.gym_env:PandaReacherEnv", "panda-reacher"),
    "vigor/BoxPusher-v0": ("vigor.envs.gym_env:BoxPusherEnv", "box-pusher"),
}


def register_environments() -> None:
    """Register the environments of :data:`ENVIRONMENTS` with gymnasium (those not registered yet)."""
    for env_id, (entry_point, _) in ENVIRONMENTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_environments()

__all__ = [
    "ACTION_BOUNDS",
    "CONTEXT_BLOCK",
    "ENVIRONMENTS",
    "BoxPusherEnv",
    "BoxPusherEpisodes",
    "EnvBatch",
    "Episodes",
    "ExpertTransitions",
    "FrameStack",
    "MixtureDistribution",
    "MixturePolicy",
    "PandaReacherEnv",
    "PlanarReacherEnv",
    "ReacherEpisodes",
    "VigorEnv",
    "VigorVecEnv",
    "component_gaussians",
    "demonstration_transitions",
    "draw_context",
    "experiment_transitions",
    "make_episodes",
    "register_environments",
    "replay_transitions",
]
