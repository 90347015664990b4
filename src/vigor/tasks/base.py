"""The protocol every task implements; nothing in ``vigor.methods`` knows which task it runs.

A task maps ProMP parameter vectors to trajectories (``trajectories``), trajectories plus contexts to
geometric-descriptor time series (``descriptors``, what the discriminators see) and to evaluation metrics
(``metrics``), and it can draw contexts and synthetic expert demonstrations. Shapes: ``N`` samples,
``T`` steps, ``dof`` degrees of freedom of the planned trajectory, ``F`` descriptor features, ``c`` context
dimensions, ``P`` end-effector coordinates (2 or 3).

All array methods take and return float64 ``torch`` tensors so that the policy update stays in one
framework; numpy inputs are accepted and converted.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

from vigor.promp import ProMP

ArrayLike = np.ndarray | torch.Tensor


def as_tensor(x: ArrayLike) -> torch.Tensor:
    """``x`` as a floating-point tensor: float32 and float64 tensors keep their precision (the policy
    update rolls out in float32, the discriminators' precision), everything else becomes float64."""
    if isinstance(x, torch.Tensor) and x.dtype in (torch.float32, torch.float64):
        return x
    return torch.as_tensor(x, dtype=torch.float64)


@dataclass
class ExpertDemonstrations:
    """Synthetic expert demonstrations for a set of contexts.

    Attributes:
        weights: ``[C, N, D]`` ProMP parameters.
        trajectories: ``[C, N, T, dof]`` trajectories as demonstrated (before any ProMP fit).
    """

    weights: np.ndarray
    trajectories: np.ndarray


class Task(ABC):
    """A task: contexts, the ProMP, descriptors, metrics, synthetic experts and the task plot."""

    name: str
    context_dim: int
    descriptor_variants: tuple[str, ...]
    #: Mean point-wise end-effector distance above which two solutions count as distinct (versatility).
    versatility_threshold: float
    #: The built-in dataset: (contexts, contexts with demonstrations, demonstrations per context).
    builtin_layout: tuple[int, int, int]
    #: Radius of the reachers' target spheres (``None`` for tasks without such targets).
    target_radius: float | None = None
    #: Matplotlib projection of the task figure's axes (``"3d"`` for 3-D end-effector paths).
    plot_projection: str | None = None

    def __init__(self, promp: ProMP, descriptor: str = "geometric") -> None:
        if descriptor not in self.descriptor_variants:
            raise ValueError(
                f"unknown descriptor {descriptor!r} for {self.name}; "
                f"choose from {list(self.descriptor_variants)}"
            )
        self.promp = promp
        self.descriptor = descriptor

    # ------------------------------------------------------------------ required
    @abstractmethod
    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` contexts, ``[n, c]``."""

    @abstractmethod
    def descriptors(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        """Geometric descriptors ``[N, T, F]`` of trajectories ``[N, T, dof]`` in contexts ``[N, c]``."""

    @abstractmethod
    def metrics(self, trajectories: ArrayLike, contexts: ArrayLike) -> dict[str, torch.Tensor]:
        """Evaluation metrics, each ``[N]``; must contain ``success_rate`` (0 or 1 per trajectory)."""

    @abstractmethod
    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        """End-effector positions ``[N, T, P]`` (for plots and the versatility measure)."""

    @abstractmethod
    def expert(self, contexts: np.ndarray, num_demos: int, rng: np.random.Generator) -> ExpertDemonstrations:
        """Synthetic, versatile, successful demonstrations for ``contexts [C, c]``."""

    @abstractmethod
    def plot_policies(
        self, axes, paths: list[np.ndarray], mean_paths: np.ndarray, contexts: np.ndarray, titles: list[str]
    ) -> None:
        """Draw per context the sample paths ``[K, S, T, P]`` and mean paths ``[K, T, P]`` per component."""

    def extra_plots(self, evaluation, contexts: np.ndarray, directory, prefix: str) -> None:
        """Task-specific figures of a split's final policies beyond the path plot (none by default);
        files go to ``directory`` named ``{prefix}_*.png``."""
        return None

    # ------------------------------------------------------------------ shared
    @property
    def num_features(self) -> int:
        """``F``: descriptor features per step."""
        probe = self.descriptors(
            self.trajectories(torch.zeros(1, self.promp.num_params, dtype=torch.float64)),
            torch.zeros(1, self.context_dim, dtype=torch.float64),
        )
        return int(probe.shape[-1])

    @property
    def num_steps(self) -> int:
        return self.promp.num_steps

    def trajectories(self, weights: ArrayLike) -> torch.Tensor:
        """Planned trajectories ``[N, T, dof]`` of ProMP parameters ``[N, D]``."""
        return self.promp.rollout(as_tensor(weights))

    def rollout(self, weights: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        """Descriptors ``[N, T, F]`` of ProMP parameters ``[N, D]`` in contexts ``[N, c]``."""
        return self.descriptors(self.trajectories(weights), contexts)

    def validate_contexts(self, contexts: np.ndarray) -> None:
        """Raise ``ValueError`` when contexts are not ``[n, c]`` finite values."""
        if contexts.ndim != 2 or contexts.shape[1] != self.context_dim:
            raise ValueError(f"contexts must have shape [n, {self.context_dim}], got {list(contexts.shape)}")
        if not np.isfinite(contexts).all():
            raise ValueError("contexts contain NaN or infinite values")


class TwoTargetReacher(Task):
    """What the planar and the Panda reacher share: a context is two target centres ``[2 P]``; the
    descriptor variants are ``geometric`` (task-specific, computed joint-major by :meth:`_geometric`),
    ``angles`` (joint angles + context) and one link-distance variant (distances of every link point of
    :meth:`link_points` to both targets, point-major, then per-joint squared velocity and acceleration);
    the metrics are :func:`two_target_metrics`."""

    target_radius: float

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
