"""Panda Reacher: the 7-DoF Franka Panda reaches target sphere 1 at some step and ends in sphere 2 (paper
C.2).

Joints 1-6 are planned by the ProMP (joint 7 is fixed at 0: it turns the hand about the axis on which the
grasp target lies, so it cannot move it), starting from a fixed configuration in front of the robot. A
context is ``[x1, y1, z1, x2, y2, z2]``: two target spheres of radius 0.05 m, each uniform within
+-0.1 m per axis around (0.5, 0.2, 0.6) and (0.3, -0.1, 0.3) (the robot base is at the origin). The
workspace of the plots is the box (0, -0.5, 0) to (1, 0.5, 1).
"""

from __future__ import annotations

import numpy as np
import torch

from vigor.promp import ProMP, linspace_centres
from vigor.tasks.base import ArrayLike, as_tensor
from vigor.tasks.panda_reacher.kinematics import (
    NUM_LINK_POINTS,
    START_POSITION,
    grasp_target,
    grasp_target_joint_major,
    link_origins,
)
from vigor.tasks.two_target import TwoTargetReacher

NUM_JOINTS = 6
NUM_STEPS = 50
TARGET_RADIUS = 0.05
TARGET_CENTRES = np.array([0.5, 0.2, 0.6, 0.3, -0.1, 0.3])
TARGET_SPREAD = 0.1  #: half-width of the uniform box around each nominal centre, per axis
WORKSPACE = (np.array([0.0, -0.5, 0.0]), np.array([1.0, 0.5, 1.0]))


def panda_promp() -> ProMP:
    """The Panda ProMP of the paper's data: 8 bases x 6 joints, 2 zero bases, centres
    ``linspace(0.01, 1.01, 10)``, width 0.005, no weight scaling, 50 steps, added to the start
    configuration."""
    return ProMP(
        num_basis=8,
        num_dof=NUM_JOINTS,
        num_steps=NUM_STEPS,
        centres=linspace_centres(0.01, 1.01, 10),
        width=0.005,
        num_zero_bases=2,
        weight_scale=1.0,
        start=tuple(float(q) for q in START_POSITION),
    )


class PandaReacher(TwoTargetReacher):
    """The Panda Reacher. Descriptor variants:

    * ``geometric`` (4 per step): distance of the grasp target to each target centre, then the squared
      joint velocity and acceleration *averaged* over the 6 joints (0-padded at the start; the planar task
      sums, the original Panda code averages);
    * ``angles`` (12): the 6 joint angles followed by the 6 context values;
    * ``jointwise`` (``2 L + 12``): distances of each of the ``L`` moving link points (see
      :func:`~.kinematics.link_origins`) to both targets (point-major: p1t1, p1t2, ...),
      then the 6 per-joint squared velocities and the 6 per-joint squared accelerations.
    """

    name = "panda-reacher"
    context_dim = 6
    action_bound = 0.5  #: rad per step; the demonstrations' increments reach 0.25
    descriptor_variants = ("geometric", "angles", "jointwise")
    #: Two solutions count as distinct when their grasp-target paths are on average 0.1 m apart: twice
    #: the target radius, as the planar threshold (1.0 for targets of radius 0.5).
    versatility_threshold = 2 * TARGET_RADIUS
    target_radius = TARGET_RADIUS
    context_limit = 2.0  # m: more than twice the arm's reach; the sampler's targets lie within 0.7

    def __init__(self, descriptor: str = "geometric") -> None:
        super().__init__(panda_promp(), descriptor)

    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return TARGET_CENTRES + rng.uniform(-TARGET_SPREAD, TARGET_SPREAD, size=(n, 6))

    @staticmethod
    def _geometric(joints: torch.Tensor, contexts: torch.Tensor) -> torch.Tensor:
        """The 4 geometric features from joint-major angles ``[6, N, T]`` and contexts ``[N, 6]``.

        Joint-major so that the FK and the means over joints work on contiguous ``[N, T]`` blocks.
        """
        _, N, T = joints.shape
        x, y, z = grasp_target_joint_major(joints)  # each [N, T]
        out = torch.zeros(N, T, 4, dtype=joints.dtype, device=joints.device)
        for target in range(2):
            centre = contexts[:, None, 3 * target : 3 * target + 3]
            dx, dy, dz = x - centre[..., 0], y - centre[..., 1], z - centre[..., 2]
            out[..., target] = torch.sqrt(dx * dx + dy * dy + dz * dz)
        first = joints[:, :, 1:] - joints[:, :, :-1]
        second = first[:, :, 1:] - first[:, :, :-1]
        out[:, 1:, 2] = first.square().mean(0)
        out[:, 2:, 3] = second.square().mean(0)
        return out

    def link_points(self, trajectories: torch.Tensor) -> torch.Tensor:
        """The moving link points of :func:`~.kinematics.link_origins`, ``[N, T, L, 3]``."""
        return link_origins(trajectories)

    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        return grasp_target(as_tensor(trajectories))


__all__ = ["NUM_LINK_POINTS", "PandaReacher", "panda_promp"]
