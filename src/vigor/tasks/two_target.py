"""What the planar and the Panda reacher share: two target spheres as the context, three descriptor
variants, the two-target metrics and the target-distance figure."""

from __future__ import annotations

from abc import abstractmethod
from pathlib import Path

import numpy as np
import torch

from vigor.plots import plot_target_distances
from vigor.tasks.base import ArrayLike, Task, as_tensor


class TwoTargetReacher(Task):
    """What the planar and the Panda reacher share: a context is two target centres ``[2 P]``; the
    descriptor variants are ``geometric`` (task-specific, computed joint-major by :meth:`_geometric`),
    ``angles`` (joint angles + context) and one link-distance variant (distances of every link point of
    :meth:`link_points` to both targets, point-major, then per-joint squared velocity and acceleration);
    the metrics are :func:`two_target_metrics`."""

    target_radius: float
    higher_is_better = frozenset({"success_rate", "total_reward"})
    headline_metrics = ("distance_to_boundary",)
    #: the one-hot of the target reached last, and the joint state (q_t and the context) in the observation
    env_options = ("target_encoding", "joint_state")

    @staticmethod
    @abstractmethod
    def _geometric(joints: torch.Tensor, contexts: torch.Tensor) -> torch.Tensor:
        """The ``geometric`` descriptors ``[N, T, 4]`` of joint-major angles ``[dof, N, T]``."""

    @abstractmethod
    def link_points(self, trajectories: torch.Tensor) -> torch.Tensor:
        """``[N, T, L, P]`` the points of the link-distance descriptor."""

    def descriptors(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        joints = as_tensor(trajectories)
        contexts = as_tensor(contexts).to(joints.dtype)
        if self.descriptor == "angles":
            return torch.cat((joints, contexts[:, None, :].expand(-1, joints.shape[1], -1)), dim=-1)
        if self.descriptor == "geometric":
            return self._geometric(joints.permute(2, 0, 1).contiguous(), contexts)
        velocity, acceleration = squared_differences(joints)
        points = self.link_points(joints)  # [N, T, L, P]
        targets = contexts.reshape(-1, 1, 1, 2, points.shape[-1])  # [N, 1, 1, target, P]
        distances = torch.linalg.vector_norm(points[:, :, :, None, :] - targets, dim=-1)  # [N, T, L, 2]
        return torch.cat((distances.flatten(2), velocity, acceleration), dim=-1)

    def rollout(self, weights: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        weights = as_tensor(weights)
        if self.descriptor != "geometric":
            return super().rollout(weights, contexts)
        # the hot path of the policy update: joint-major throughout, no [N, T, dof] trajectory
        return self._geometric(self.promp.rollout_dof_major(weights), as_tensor(contexts).to(weights.dtype))

    def target_distances(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        """End-effector distances to both target centres, ``[N, T, 2]``."""
        end_effector = self.end_effector_path(trajectories)
        targets = as_tensor(contexts).to(end_effector.dtype).reshape(-1, 1, 2, end_effector.shape[-1])
        return torch.linalg.vector_norm(end_effector[:, :, None, :] - targets, dim=-1)

    def metrics(self, trajectories: ArrayLike, contexts: ArrayLike) -> dict[str, torch.Tensor]:
        joints = as_tensor(trajectories)
        distances = self.target_distances(joints, contexts)
        return two_target_metrics(distances[..., 0], distances[..., 1], self.target_radius, joints)


def squared_differences(trajectories: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-joint squared velocity and acceleration, zero-padded at the start.

    Args:
        trajectories: ``[N, T, dof]``.

    Returns:
        ``(velocity, acceleration)``, each ``[N, T, dof]``; velocity is 0 at step 0, acceleration at 0 and 1.
    """
    velocity = torch.zeros_like(trajectories)
    acceleration = torch.zeros_like(trajectories)
    first = trajectories[:, 1:] - trajectories[:, :-1]
    second = first[:, 1:] - first[:, :-1]
    torch.mul(first, first, out=velocity[:, 1:])
    torch.mul(second, second, out=acceleration[:, 2:])
    return velocity, acceleration


def smoothness_penalties(trajectories: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``velocity_penalty`` and ``acceleration_penalty`` ``[N]``: means over steps and joints of the squared
    first and second differences (no padding: ``T-1`` and ``T-2`` steps)."""
    velocity = ((trajectories[:, 1:] - trajectories[:, :-1]) ** 2).mean(dim=(1, 2))
    acceleration = ((trajectories[:, 2:] - 2 * trajectories[:, 1:-1] + trajectories[:, :-2]) ** 2).mean(
        dim=(1, 2)
    )
    return velocity, acceleration


def two_target_metrics(
    distance_1: torch.Tensor, distance_2: torch.Tensor, radius: float, trajectories: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The reacher metrics shared by the planar and Panda tasks.

    Target 1 counts when reached at any step, target 2 only at the last step; there is no ordering
    constraint (as in the original code).

    Args:
        distance_1, distance_2: ``[N, T]`` end-effector distances to the target centres.
        radius: target radius.
        trajectories: ``[N, T, dof]`` joint trajectories (for the smoothness penalties).
    """
    to_center = distance_1.min(dim=1).values + distance_2[:, -1]
    boundary_1 = torch.clamp(distance_1 - radius, min=0.0).min(dim=1).values
    boundary_2 = torch.clamp(distance_2[:, -1] - radius, min=0.0)
    to_boundary = boundary_1 + boundary_2
    velocity, acceleration = smoothness_penalties(trajectories)
    return {
        "success_rate": (to_boundary == 0).to(torch.float64),
        "distance_to_boundary": to_boundary,
        "distance_to_center": to_center,
        "velocity_penalty": velocity,
        "acceleration_penalty": acceleration,
        "total_reward": -(to_boundary + velocity + acceleration),
    }


def target_distance_figure(
    task: TwoTargetReacher, evaluation, contexts: np.ndarray, directory: Path, prefix: str
):
    """Distance of each component's mean path to both targets over time (a task :data:`~.base.Figure`)."""
    file = Path(directory) / f"{prefix}_target_distances.png"
    plot_target_distances(
        evaluation.mean_paths, contexts, task.target_radius, file,
        title=f"{prefix} contexts: distance to the targets (mean path per component)",
    )  # fmt: skip
    return [file]
