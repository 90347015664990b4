"""A task of one's own, in one file: a 1-link arm that ends its movement in a target circle.

This is the example of ``docs/new-task.md``, written only from the documented extension point
(:class:`vigor.tasks.base.Task` and :class:`vigor.tasks.base.TaskSpec`); ``tests/test_new_task.py``
registers it and trains VIGOR on it.

The arm has unit length and starts at angle 0; a context is a target centre ``(x, y)`` on the unit circle.
Every target can be reached two ways, turning counter-clockwise or clockwise, so the expert is versatile.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch

from vigor.plots import draw_traces
from vigor.promp import ProMP, linspace_centres
from vigor.tasks.base import ArrayLike, BuiltinData, ExpertDemonstrations, Task, TaskSpec, as_tensor

NUM_STEPS = 20
TARGET_RADIUS = 0.2


class OneLinkReacher(Task):
    """Descriptors per step: distance of the tip to the target centre, squared angular velocity."""

    name = "one-link-reacher"
    context_dim = 2
    descriptor_variants = ("geometric",)
    versatility_threshold = 0.5  # mean tip distance between two different solutions
    headline_metrics = ("distance_to_target",)  # lower is better: not in higher_is_better

    def __init__(self, descriptor: str = "geometric") -> None:
        promp = ProMP(
            num_basis=4, num_dof=1, num_steps=NUM_STEPS, centres=linspace_centres(0.0, 1.0, 5), width=0.02,
            num_zero_bases=1,
        )  # fmt: skip
        super().__init__(promp, descriptor)

    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        angle = rng.uniform(0.6, 2 * np.pi - 0.6, n)
        return np.stack((np.cos(angle), np.sin(angle)), axis=1)

    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        angle = as_tensor(trajectories)[..., 0]
        return torch.stack((torch.cos(angle), torch.sin(angle)), dim=-1)

    def descriptors(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        angles = as_tensor(trajectories)
        targets = as_tensor(contexts).to(angles.dtype)[:, None, :]
        distance = torch.linalg.vector_norm(self.end_effector_path(angles) - targets, dim=-1)  # [N, T]
        velocity = torch.zeros_like(distance)
        velocity[:, 1:] = (angles[:, 1:, 0] - angles[:, :-1, 0]) ** 2
        return torch.stack((distance, velocity), dim=-1)

    def metrics(self, trajectories: ArrayLike, contexts: ArrayLike) -> dict[str, torch.Tensor]:
        final = self.descriptors(trajectories, contexts)[:, -1, 0].double()
        return {"success_rate": (final < TARGET_RADIUS).double(), "distance_to_target": final}


def expert(
    task: OneLinkReacher, contexts: np.ndarray, num_demos: int, rng: np.random.Generator
) -> ExpertDemonstrations:
    """Minimum-jerk turns to each target, alternately counter-clockwise and clockwise, ending within
    half the target radius of its centre."""
    phase = np.linspace(0.0, 1.0, NUM_STEPS)
    profile = 10 * phase**3 - 15 * phase**4 + 6 * phase**5
    counter_clockwise = np.mod(np.arctan2(contexts[:, 1], contexts[:, 0]), 2 * np.pi)  # [C]
    ends = np.stack([counter_clockwise - 2 * np.pi * (i % 2) for i in range(num_demos)], axis=1)  # [C, N]
    ends = ends + rng.uniform(-0.1, 0.1, ends.shape) * TARGET_RADIUS
    trajectories = (ends[..., None] * profile)[..., None]  # [C, N, T, 1]
    return ExpertDemonstrations(weights=task.promp.fit(trajectories), trajectories=trajectories)


def draw_policies(
    task: OneLinkReacher,
    axes: Sequence,
    paths: Sequence[np.ndarray],
    mean_paths: np.ndarray,
    contexts: np.ndarray,
    titles: Sequence[str],
) -> None:
    """Tip paths per component around the unit circle, with the target."""
    for ax, sample_paths, means, context, title in zip(
        axes, paths, mean_paths, contexts, titles, strict=True
    ):
        draw_traces(ax, sample_paths, means)
        ax.add_patch(plt.Circle(tuple(context), TARGET_RADIUS, fill=False, color="black"))
        ax.set_xlim(-1.4, 1.4)
        ax.set_ylim(-1.4, 1.4)
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=8)


SPEC = TaskSpec(
    name="one-link-reacher",
    make=OneLinkReacher,
    expert=expert,
    builtin=BuiltinData(layout=(20, 6, 4)),  # 20 contexts, the first 6 with 4 demonstrations each
    draw_policies=draw_policies,
)
