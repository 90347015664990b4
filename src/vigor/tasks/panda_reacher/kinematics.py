"""Forward kinematics of the Franka Emika Panda, written out by hand (no pinocchio, no URDF parsing).

The chain is the one of the original code's ``panda_pinocchio.urdf``:
``T = prod_i [Trans(xyz_i) RotX(roll_i) RotZ(q_i)]`` over joints 1-7, then ``Trans(0, 0, 0.107)`` (flange,
``panda_link8``), ``RotZ(-pi/4)`` (hand) and ``Trans(0, 0, 0.105)`` (``panda_grasptarget``). Every fixed
rotation is a roll of +-pi/2 about x, i.e. an axis permutation with a sign flip; they are applied as such
(exactly, not with ``cos(pi/2) = 6e-17``).

Only joints 1-6 are controlled: joint 7 is fixed at 0, and since it turns the flange about the axis on which
the grasp target lies it could not move it anyway. All functions therefore take 6 joint angles. The grasp
target is ``0.212`` m (flange 0.107 + hand 0.105) along joint 7's z axis from joint 7's origin.

Three ways in, for three kinds of callers:

* :func:`grasp_target`, :func:`link_origins`, :func:`grasp_target_jacobian`: ``[..., 6]`` batches (torch or
  numpy), for descriptors, plots and inverse kinematics;
* :func:`grasp_target_joint_major`: the hot path of the policy update (92,160 rollouts x 50 steps per
  iteration), joint-major ``[6, ...]`` in, ``[3, ...]`` out, the same element-wise formula on flat
  vectors in cache-sized chunks (faster than :func:`grasp_target` on ``[N, 6]``: trailing axes of length
  3 to 6 are slow in torch; BENCHMARKS.md has the timing);
* :func:`panda_mjcf_path`: a MuJoCo model of the same arm (``panda.xml`` beside this module), for simulated
  tasks.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch

from vigor.tasks.base import ArrayLike, as_tensor

NUM_JOINTS = 6
#: Joint limits ``[6, 2]`` (rad) of joints 1-6, from the Panda URDF. The original code never enforces them;
#: the synthetic expert keeps its demonstrations inside.
JOINT_LIMITS = np.array(
    [
        [-2.9671, 2.9671],
        [-1.8326, 1.8326],
        [-2.9671, 2.9671],
        [-3.1416, 0.0873],
        [-2.9671, 2.9671],
        [-0.0873, 3.8223],
    ]
)
#: Limit of joint 7 (fixed at 0 here; the MJCF model has it).
JOINT7_LIMIT = 2.9671
#: Start configuration of every Panda trajectory (``promp_fits/start_position.npy``), joints 1-6 (rad).
START_POSITION = np.array([-0.00164, 0.27306, -0.00227, -2.08909, 0.00078, 2.32405])

#: ``(xyz, roll)`` of the joint origins (``rpy = (roll, 0, 0)``, roll in multiples of pi/2) of joints 1-7.
JOINT_ORIGINS: tuple[tuple[tuple[float, float, float], int], ...] = (
    ((0.0, 0.0, 0.333), 0),
    ((0.0, 0.0, 0.0), -1),
    ((0.0, -0.316, 0.0), 1),
    ((0.0825, 0.0, 0.0), 1),
    ((-0.0825, 0.384, 0.0), -1),
    ((0.0, 0.0, 0.0), 1),
    ((0.088, 0.0, 0.0), 1),
)
FLANGE_OFFSET = 0.107
GRASP_OFFSET = 0.105
#: Distance of the grasp target from joint 7's origin along joint 7's z axis.
_TOOL = FLANGE_OFFSET + GRASP_OFFSET

#: The points of :func:`link_origins`, in order. Joints 1 and 2 have their origins at the fixed shoulder
#: (0, 0, 0.333) and joint 6's origin coincides with joint 5's, so those are left out; the flange adds a
#: point between the wrist and the grasp target.
LINK_POINT_NAMES = ("joint3", "joint4", "joint5", "joint7", "flange", "grasptarget")
NUM_LINK_POINTS = len(LINK_POINT_NAMES)

#: Elements per chunk of the joint-major fast path: small enough that the ~15 temporaries stay in L2.
_CHUNK = 8192


def panda_mjcf_path() -> Path:
    """Path of the MuJoCo model ``panda.xml`` beside this module (bodies ``link0``..``link7``, ``hand``, site
    ``grasptarget``, joints ``joint1``..``joint7``, position actuators ``actuator1``..``actuator7``)."""
    return Path(str(resources.files("vigor.tasks.panda_reacher") / "panda.xml"))


# ------------------------------------------------------------------------------------------- fast path
def _grasp_target_from_trig(c: list[torch.Tensor], s: list[torch.Tensor]) -> tuple[torch.Tensor, ...]:
    """Grasp target ``(x, y, z)`` from the cosines and sines of joints 1-6 (any common shape).

    The point is carried from joint 6's frame down to the base: in frame ``i`` (after joint ``i``'s
    rotation) it is ``(A_i, B_i, C_i)``; ``RotZ(q_i)`` mixes A and B, ``RotX(+pi/2)`` maps ``(a, b, c)`` to
    ``(a, -c, b)`` and ``RotX(-pi/2)`` to ``(a, c, -b)``, then the joint's offset is added.
    """
    a7 = JOINT_ORIGINS[6][0][0]
    # joint 6: the point is (a7, -tool, 0) in frame 6 (joint 7's RotX(pi/2) turns the tool z into -y).
    u = c[5] * a7 + s[5] * _TOOL  # frame 5, x
    w = s[5] * a7 - c[5] * _TOOL  # frame 5, z (y is 0)
    # joint 5 (RotX(-pi/2), offset (-0.0825, 0.384, 0)); frame-4 coordinates.
    a4 = c[4] * u - 0.0825
    b4 = w + 0.384
    neg_c4 = s[4] * u  # C4 = -s5 u; joint 4's RotX(pi/2) negates it again
    # joint 4 (RotX(pi/2), offset (0.0825, 0, 0)); frame-3 coordinates.
    a3 = c[3] * a4 - s[3] * b4 + 0.0825
    b3 = neg_c4
    c3 = s[3] * a4 + c[3] * b4
    # joint 3 (RotX(pi/2), offset (0, -0.316, 0)); frame-2 coordinates.
    a2 = c[2] * a3 - s[2] * b3
    b2 = -c3 - 0.316
    c2 = s[2] * a3 + c[2] * b3
    # joint 2 (RotX(-pi/2), no offset); frame-1 coordinates.
    a1 = c[1] * a2 - s[1] * b2
    b1 = c2
    c1 = -(s[1] * a2 + c[1] * b2)
    # joint 1 (no rotation, offset (0, 0, 0.333)).
    return c[0] * a1 - s[0] * b1, s[0] * a1 + c[0] * b1, c1 + 0.333


def grasp_target_joint_major(q: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Grasp-target positions of joint-major configurations: the hot path of the policy update.

    Works on flat chunks of ``_CHUNK`` configurations so the temporaries stay in cache (4.6 M float32
    configurations take about 0.2-0.3 s on one core).

    Args:
        q: ``[6, *batch]`` joint angles of joints 1-6 (float32 or float64; made contiguous if needed).
        out: optional ``[3, *batch]`` tensor of ``q``'s dtype to write into.

    Returns:
        ``[3, *batch]`` positions ``(x, y, z)`` in metres, ``q``'s dtype.
    """
    q = as_tensor(q)
    if q.shape[0] != NUM_JOINTS:
        raise ValueError(f"q must be joint-major [6, ...], got {list(q.shape)}")
    batch = q.shape[1:]
    flat = q.reshape(NUM_JOINTS, -1)
    if out is None:
        out = torch.empty(3, *batch, dtype=q.dtype, device=q.device)
    out_flat = out.view(3, -1)
    total = flat.shape[1]
    for start in range(0, total, _CHUNK):
        chunk = flat[:, start : start + _CHUNK]
        cos, sin = torch.cos(chunk), torch.sin(chunk)
        x, y, z = _grasp_target_from_trig(list(cos.unbind(0)), list(sin.unbind(0)))
        out_flat[0, start : start + _CHUNK] = x
        out_flat[1, start : start + _CHUNK] = y
        out_flat[2, start : start + _CHUNK] = z
    return out


def grasp_target(q: ArrayLike) -> torch.Tensor:
    """Grasp-target (``panda_grasptarget``) positions.

    Args:
        q: ``[..., 6]`` joint angles of joints 1-6 (rad); a float32/float64 tensor keeps its dtype, anything
            else (numpy included) becomes float64.

    Returns:
        ``[..., 3]`` positions in metres (base frame).
    """
    q = as_tensor(q)
    joints = q.movedim(-1, 0)
    x, y, z = _grasp_target_from_trig(list(torch.cos(joints).unbind(0)), list(torch.sin(joints).unbind(0)))
    return torch.stack((x, y, z), dim=-1)


# -------------------------------------------------------------------------------------- generic chain
def _roll(matrix: torch.Tensor, roll: int) -> torch.Tensor:
    """``matrix @ RotX(roll * pi/2)`` for ``roll`` in {-1, 0, 1}, as a column permutation (exact)."""
    if roll == 0:
        return matrix
    x, y, z = matrix.unbind(-1)
    # RotX(pi/2) has columns (x, z, -y); RotX(-pi/2) has columns (x, -z, y).
    return torch.stack((x, z, -y) if roll == 1 else (x, -z, y), dim=-1)


def _frames(q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Rotations ``[..., 3, 3]`` and origins ``[..., 3]`` of the frames of joints 1-7 (joint 7 at 0)."""
    cos, sin = torch.cos(q), torch.sin(q)
    rotation = torch.eye(3, dtype=q.dtype, device=q.device).expand(*q.shape[:-1], 3, 3)
    origin = torch.zeros(*q.shape[:-1], 3, dtype=q.dtype, device=q.device)
    rotations, origins = [], []
    for joint, (xyz, roll) in enumerate(JOINT_ORIGINS):
        origin = origin + rotation @ torch.tensor(xyz, dtype=q.dtype, device=q.device)
        rotation = _roll(rotation, roll)
        if joint < NUM_JOINTS:  # RotZ(q): new x = c x + s y, new y = -s x + c y
            c, s = cos[..., joint, None], sin[..., joint, None]
            x, y, z = rotation.unbind(-1)
            rotation = torch.stack((c * x + s * y, c * y - s * x, z), dim=-1)
        rotations.append(rotation)
        origins.append(origin)
    return rotations, origins


def link_origins(q: ArrayLike) -> torch.Tensor:
    """The moving points of the arm (for link-wise descriptors), see :data:`LINK_POINT_NAMES`.

    Args:
        q: ``[..., 6]`` joint angles of joints 1-6 (rad).

    Returns:
        ``[..., 6, 3]`` positions: origins of the frames of joints 3, 4, 5 (= 6) and 7, the flange
        (``panda_link8`` / hand origin) and the grasp target.
    """
    rotations, origins = _frames(as_tensor(q))
    axis_7 = rotations[6][..., 2]
    flange = origins[6] + FLANGE_OFFSET * axis_7
    target = origins[6] + _TOOL * axis_7
    return torch.stack((origins[2], origins[3], origins[4], origins[6], flange, target), dim=-2)


def grasp_target_jacobian(q: ArrayLike) -> torch.Tensor:
    """Positional (geometric) Jacobian of the grasp target with respect to joints 1-6.

    Column ``i`` is ``z_i x (p - o_i)``: the velocity of the grasp target ``p`` for a unit rate of joint
    ``i`` turning about its z axis ``z_i`` through its origin ``o_i``.

    Args:
        q: ``[..., 6]`` joint angles (rad).

    Returns:
        ``[..., 3, 6]`` in metres per radian.
    """
    return grasp_target_and_jacobian(q)[1]


def grasp_target_and_jacobian(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Both at once (one pass over the chain), for inverse kinematics: ``[..., 3]`` and ``[..., 3, 6]``."""
    rotations, origins = _frames(as_tensor(q))
    target = origins[6] + _TOOL * rotations[6][..., 2]
    columns = [
        torch.linalg.cross(rotations[i][..., 2], target - origins[i], dim=-1) for i in range(NUM_JOINTS)
    ]
    return target, torch.stack(columns, dim=-1)


__all__ = [
    "JOINT_LIMITS",
    "JOINT_ORIGINS",
    "JOINT7_LIMIT",
    "LINK_POINT_NAMES",
    "NUM_JOINTS",
    "NUM_LINK_POINTS",
    "START_POSITION",
    "grasp_target",
    "grasp_target_and_jacobian",
    "grasp_target_jacobian",
    "grasp_target_joint_major",
    "link_origins",
    "panda_mjcf_path",
]
