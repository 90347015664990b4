"""Planar Reacher: a 5-link planar arm reaches target 1 at some step and ends in target 2 (paper C.1).

Links have unit length, the base sits at the origin and all joints start at 0, so the end effector starts at
(5, 0). A context is ``[x1, y1, x2, y2]``: two target circles of radius 0.5 drawn from isotropic Gaussians
(sd 0.5) around (0.5, 2.5) and (0.5, -2.5).
"""

from __future__ import annotations

import numpy as np
import torch

from vigor.promp import ProMP, linspace_centres
from vigor.tasks.base import ArrayLike, as_tensor
from vigor.tasks.two_target import TwoTargetReacher

NUM_LINKS = 5
NUM_STEPS = 30
TARGET_RADIUS = 0.5
TARGET_MEANS = np.array([0.5, 2.5, 0.5, -2.5])
TARGET_STD = 0.5


def planar_promp() -> ProMP:
    """The planar ProMP of the paper's data: 5 bases x 5 joints, 2 zero bases, centres
    ``linspace(-0.01, 1.01, 7)`` (the mp_lib version that generated the shipped demonstrations), width
    0.005, weight scale 0.5, 30 steps, start at 0."""
    return ProMP(
        num_basis=5,
        num_dof=NUM_LINKS,
        num_steps=NUM_STEPS,
        centres=linspace_centres(-0.01, 1.01, 7),
        width=0.005,
        num_zero_bases=2,
        weight_scale=0.5,
    )


def forward_kinematics(angles: ArrayLike) -> torch.Tensor:
    """Link end points of the planar arm.

    Args:
        angles: ``[..., 5]`` relative joint angles (rad).

    Returns:
        ``[..., 6, 2]`` points: the base (origin) followed by the 5 link ends; the last is the end effector.
    """
    angles = as_tensor(angles)
    absolute = torch.cumsum(angles, dim=-1)
    steps = torch.stack((torch.cos(absolute), torch.sin(absolute)), dim=-1)
    points = torch.cumsum(steps, dim=-2)
    return torch.cat((torch.zeros_like(points[..., :1, :]), points), dim=-2)


def _end_effector_xy(joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """End-effector coordinates ``([N, T], [N, T])`` of joint angles laid out joint-major, ``[5, N, T]``."""
    absolute = torch.cumsum(joints, dim=0)
    return torch.cos(absolute).sum(0), torch.sin(absolute).sum(0)


class PlanarReacher(TwoTargetReacher):
    """The 5-link Planar Reacher. Descriptor variants:

    * ``geometric`` (4 per step): distance of the end effector to each target centre, the squared joint
      velocity and acceleration *summed* over joints (0-padded at the start);
    * ``angles`` (9): the 5 joint angles followed by the 4 context values;
    * ``linkwise`` (20): distances of each link end to both targets (link-major: l1t1, l1t2, l2t1, ...),
      then the 5 per-joint squared velocities and the 5 per-joint squared accelerations.
    """

    name = "planar-reacher"
    context_dim = 4
    action_bound = 1.0  #: rad per step; demonstrated increments reach 0.60 (built in), 0.76 (human fits)
    descriptor_variants = ("geometric", "angles", "linkwise")
    versatility_threshold = 1.0
    target_radius = TARGET_RADIUS
    context_limit = 10.0  # twice the arm's reach (5 links of length 1); the sampler's targets lie within 4

    def __init__(self, descriptor: str = "geometric") -> None:
        super().__init__(planar_promp(), descriptor)

    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return TARGET_MEANS + TARGET_STD * rng.standard_normal((n, 4))

    @staticmethod
    def _geometric(joints: torch.Tensor, contexts: torch.Tensor) -> torch.Tensor:
        """The 4 geometric features, written out op by op: this runs on every policy sample (30,720 per
        iteration). Joints are moved outermost so that sums over joints are plain adds of contiguous
        blocks (reductions over a trailing axis of length 5 are slow), and only the end effector is
        computed, not every link point.

        Args:
            joints: ``[5, N, T]`` joint angles, joint-major; contexts: ``[N, 4]``.
        """
        x, y = _end_effector_xy(joints)
        out = torch.zeros(*joints.shape[1:], 4, dtype=joints.dtype, device=joints.device)
        out[..., 0] = torch.hypot(x - contexts[:, None, 0], y - contexts[:, None, 1])
        out[..., 1] = torch.hypot(x - contexts[:, None, 2], y - contexts[:, None, 3])
        first = joints[:, :, 1:] - joints[:, :, :-1]
        second = first[:, :, 1:] - first[:, :, :-1]
        out[:, 1:, 2] = first.square().sum(0)
        out[:, 2:, 3] = second.square().sum(0)
        return out

    def link_points(self, trajectories: torch.Tensor) -> torch.Tensor:
        """The 5 link ends, ``[N, T, 5, 2]``."""
        return forward_kinematics(trajectories)[:, :, 1:]

    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        x, y = _end_effector_xy(as_tensor(trajectories).permute(2, 0, 1).contiguous())
        return torch.stack((x, y), dim=-1)
