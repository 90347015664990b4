"""Box Pusher (paper C.3): a vertical rod pushes a 2 kg, 10 cm box across a table to a target pose.

**Frame and rod.** The scene's world frame (``scene.py``): the box starts centred at ``BOX_START =
(0.5, 0, yaw 0)``; ``x`` points away from the robot, ``y`` to its left. The policy plans the rod's ``x, y``
path in task space; it is executed by a compliant x-y stage (mode ``stage``, training and evaluation) or
by the Panda arm through inverse kinematics (mode ``panda``, :mod:`.panda_execution`), which both yield when
the rod pushes the box, so the executed path deviates from the planned one during contact (paper Figure 10).

**ProMP** (:func:`box_pusher_promp`): 7 normalised RBF bases x 2 dimensions (x, y), 50 steps, centres
``linspace(0, 1, 7)``, width (variance) 0.005 as the reachers, no zero bases: the start point is part of
the plan. Parameters are in units of 0.1 m relative to the box's start centre (``weight_scale = 0.1``,
``start = BOX_START[:2]``), so the policy initialisation ``N(0, init_mean_std^2 I)`` with
``init_mean_std = 1`` gives paths whose knots lie within about 10 cm of the box: around and through it.
Where the planned start lies inside the box (or within the rod radius + 1 mm of it), the simulation starts
the rod at the nearest point just outside the box (:func:`.physics.resolve_start`) and leaves the plan
unchanged, so the servo pushes the box away as a compliant robot commanded into it would.

**Contexts** ``[dx, dy, dtheta]``: the target box pose relative to the start pose (m, m, rad), drawn
(:meth:`BoxPusher.sample_contexts`) as ``dx ~ U(0.10, 0.22)``, ``|dy| ~ U(0, 0.05)`` and
``dtheta = ROTATION_SLOPE * dy + r`` (slope 8 rad/m) with the *residual* ``r ~ U(-0.15, 0.15)``: pushing
a box sideways turns it (a straight push 1.5 cm off centre moves it 1.1 cm sideways and turns it by
0.2 rad over 16 cm), so rotation and sideways shift are correlated, with an independent spread;
``|dtheta| <= 0.55`` rad. The ranges bound what the synthetic expert reaches in one smooth push; it
does not reach every draw (large sideways shifts with large rotations fail its search), so only contexts
with demonstrations are known to be solvable, and the packaged dataset has demonstrations for all its
contexts (the ones ``builtin`` hides become the test contexts).
Context ``i`` of every draw has its residual in third ``i % 3`` of the range (below / about / above
the rotation the shift predicts) and
``dy`` of sign ``(-1)^(i // 3)``, so every block of 6 consecutive contexts covers each stratum of the
displacement-rotation correlation twice, once per side (the paper's balanced training contexts).

**Descriptors** (19 per step, ``geometric``), from the *planned* rod position ``p_t`` (no simulation), in
units of 0.1 m (``DESCRIPTOR_UNIT``) so that the discriminators see values of order 1:

====== =====================================================================================
0-3    distances of ``p_t`` to the start box's corners ``(+h,+h), (-h,+h), (-h,-h), (+h,-h)`` (box
       frame, ``h = 0.05`` m: front-left, back-left, back-right, front-right)
4-7    distances to the start box's edge midpoints ``(+h,0), (0,+h), (-h,0), (0,-h)`` (front, left,
       back, right faces)
8-15   the same 8 points of the target box (its pose ``BOX_START + context``)
16, 17 distances to the start and the target box centres
18     squared planned speed ``|p_t - p_{t-1}|^2 / dt^2`` in ``(0.1 m/s)^2``, ``dt`` = 2.5 s / 49 the knot
       spacing (0 at step 0)
====== =====================================================================================

``online`` (the paper's "online" ablation): features 0-7 and 16 are taken to the *current* box pose of the
simulated rollout at each knot instead of the start pose (the target block is unchanged); it simulates
every rollout, so it is far slower.

**Metrics** (``stage`` simulation, :func:`.physics.simulate`, threads over episodes):
``distance_to_target`` is the mean distance between the final box's 4 corners and the target box's 4
corners, matched by identity (corner ``i`` to corner ``i``: a box turned by 90 degrees onto its own
footprint is 0.1 m = one edge off, since the target is a pose, not a footprint); ``success_rate`` is
``distance_to_target < 0.015`` m (paper C.3); ``position_error`` (m) and ``angle_error`` (rad, absolute)
of the final pose are reported alongside; all but ``success_rate`` are lower-is-better.
"""

from __future__ import annotations

import math
import os
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from vigor.errors import UserError
from vigor.promp import ProMP, linspace_centres
from vigor.tasks.base import ArrayLike, Task, as_tensor
from vigor.tasks.box_pusher.panda_execution import simulate_panda
from vigor.tasks.box_pusher.physics import simulate
from vigor.tasks.box_pusher.scene import BOX_HALF_SIZE, BOX_START

NUM_STEPS = 50
NUM_BASIS = 7
#: Length unit of the ProMP parameters and of the descriptors, m.
DESCRIPTOR_UNIT = 0.1
#: Seconds between two knots of a planned path (physics.PushSettings().duration over T - 1 intervals).
KNOT_SPACING = 2.5 / (NUM_STEPS - 1)
SUCCESS_DISTANCE = 0.015  # m, mean corner distance (paper C.3)
#: Context ranges: forward shift, sideways shift (m), the rotation per metre of sideways shift and the
#: half-width of the independent rotation residual (rad).
FORWARD_RANGE = (0.10, 0.22)
SIDEWAYS_LIMIT = 0.05
ROTATION_SLOPE = 8.0
RESIDUAL_LIMIT = 0.15
NUM_STRATA = 3  #: residual thirds; with 2 sides, 6 contexts per balanced block
#: Box-frame points whose distances are descriptors: 4 corners, 4 edge midpoints, the centre.
_H = float(BOX_HALF_SIZE[0])
BOX_POINTS = np.array(
    [[_H, _H], [-_H, _H], [-_H, -_H], [_H, -_H], [_H, 0.0], [0.0, _H], [-_H, 0.0], [0.0, -_H], [0.0, 0.0]]
)
CORNERS = BOX_POINTS[:4]
NUM_FEATURES = 19
_CHUNK = 512  # samples per chunk of the descriptor computation (512 x 50 x 18 float32: 1.8 MB)
#: Packaged expert dataset (next to this module), made by ``vigor demos generate box-pusher``.
PACKAGED_DATASET = "demos.npz"


def box_pusher_promp() -> ProMP:
    """7 bases x 2 task-space dimensions, 50 steps, parameters in 0.1 m relative to the box start."""
    return ProMP(
        num_basis=NUM_BASIS,
        num_dof=2,
        num_steps=NUM_STEPS,
        centres=linspace_centres(0.0, 1.0, NUM_BASIS),
        width=0.005,
        num_zero_bases=0,
        weight_scale=DESCRIPTOR_UNIT,
        start=(float(BOX_START[0]), float(BOX_START[1])),
    )


def packaged_dataset_path() -> Path:
    """The shipped expert dataset (36 contexts, all with 3 demonstrations each)."""
    return Path(str(resources.files("vigor.tasks.box_pusher") / PACKAGED_DATASET))


def box_points(poses: ArrayLike, points: np.ndarray = BOX_POINTS) -> torch.Tensor:
    """World positions ``[..., M, 2]`` of box-frame ``points [M, 2]`` for box poses ``[..., 3]``
    (centre ``x, y``, yaw)."""
    poses = as_tensor(poses)
    local = torch.as_tensor(points, dtype=poses.dtype)
    cos, sin = torch.cos(poses[..., 2:3]), torch.sin(poses[..., 2:3])  # [..., 1]
    x = poses[..., 0:1] + cos * local[:, 0] - sin * local[:, 1]
    y = poses[..., 1:2] + sin * local[:, 0] + cos * local[:, 1]
    return torch.stack((x, y), dim=-1)


def corner_distance(poses: ArrayLike, targets: ArrayLike) -> torch.Tensor:
    """Mean distance ``[...]`` between the corners of boxes at ``poses [..., 3]`` and at ``targets [..., 3]``,
    corner ``i`` matched with corner ``i`` (module docstring)."""
    difference = box_points(poses, CORNERS) - box_points(as_tensor(targets), CORNERS)
    return torch.linalg.vector_norm(difference, dim=-1).mean(-1)


def target_poses(contexts: ArrayLike) -> torch.Tensor:
    """World target poses ``[N, 3]`` of contexts ``[N, 3]``."""
    contexts = as_tensor(contexts)
    return contexts + torch.as_tensor(BOX_START, dtype=contexts.dtype)


def _simulation_threads() -> int:
    """Threads for batched episodes: ``VIGOR_SIM_THREADS``, else the run's torch threads (``--threads``,
    ``OMP_NUM_THREADS`` or the job's cores, :func:`vigor.runtime.configure_threads`), at most 8."""
    text = os.environ.get("VIGOR_SIM_THREADS", "").strip()
    if text:
        if not text.isdigit() or not 1 <= int(text) <= 4096:
            raise UserError(f"VIGOR_SIM_THREADS={text[:20]!r}: give a whole number of threads from 1 to 4096")
        return int(text)
    return max(1, min(8, torch.get_num_threads()))


class BoxPusher(Task):
    """The Box Pusher (module docstring). Descriptor variants ``geometric`` (default) and ``online``."""

    name = "box-pusher"
    context_dim = 3
    descriptor_variants = ("geometric", "online")
    env_options = ("online",)  #: the descriptors computed online from the simulated state
    #: descriptor units (0.1 m, 0.1 m/s) per step: the start offsets reach 1.1, the speeds 4
    action_bound = 10.0
    #: Two pushes are distinct when their planned rod paths are on average 1.5 cm apart: the task's own
    #: length scale (the success threshold), and enough to change the outcome of a push (a straight push
    #: 1.5 cm off centre turns the box by 0.2 rad over 16 cm). The expert's strategies (centre, 3 cm
    #: left, 3 cm right of it) end up 1.4-3.7 cm apart after their searches, so 3 cm or the suggested
    #: 5 cm would call most of them one solution.
    versatility_threshold = 0.015
    #: m forward and sideways of the start box (the sampler: 0.22 and 0.05) and any rotation (rad)
    context_limit = (1.0, 1.0, math.pi)
    headline_metrics = ("distance_to_target",)

    def __init__(self, descriptor: str = "geometric", mode: str = "stage") -> None:
        super().__init__(box_pusher_promp(), descriptor)
        if mode not in ("stage", "panda"):
            raise ValueError(f"unknown Box Pusher mode {mode!r}; choose 'stage' or 'panda'")
        self.mode = mode
        self._start_points = box_points(torch.as_tensor(BOX_START, dtype=torch.float64))  # [9, 2]

    # ------------------------------------------------------------------ contexts
    def sample_contexts(self, n: int, rng: np.random.Generator) -> np.ndarray:
        index = np.arange(n)
        stratum, side = index % NUM_STRATA, np.where((index // NUM_STRATA) % 2 == 0, 1.0, -1.0)
        width = 2 * RESIDUAL_LIMIT / NUM_STRATA
        residual = -RESIDUAL_LIMIT + width * (stratum + rng.uniform(0.0, 1.0, n))
        forward = rng.uniform(*FORWARD_RANGE, n)
        sideways = side * rng.uniform(0.0, SIDEWAYS_LIMIT, n)
        return np.stack((forward, sideways, ROTATION_SLOPE * sideways + residual), axis=1)

    def context_strata(self, contexts: np.ndarray) -> np.ndarray:
        """The (residual third, side) cell of each context, 0-5: the paper balances the training contexts
        over the correlation of sideways shift and rotation (C.3), as :meth:`sample_contexts` draws them."""
        contexts = np.asarray(contexts, dtype=np.float64)
        residual = contexts[:, 2] - ROTATION_SLOPE * contexts[:, 1]
        third = np.floor((residual + RESIDUAL_LIMIT) / (2 * RESIDUAL_LIMIT / NUM_STRATA))
        return np.clip(third, 0, NUM_STRATA - 1).astype(np.int64) + NUM_STRATA * (contexts[:, 1] < 0)

    # ------------------------------------------------------------------ descriptors
    def descriptors(self, trajectories: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        paths = as_tensor(trajectories)
        contexts = as_tensor(contexts).to(paths.dtype)
        units = (paths - torch.as_tensor(BOX_START[:2], dtype=paths.dtype)) / DESCRIPTOR_UNIT
        current = None
        if self.descriptor == "online":
            current = torch.as_tensor(self.simulate(paths).box_path, dtype=paths.dtype)
        return self._features(units.permute(2, 0, 1), contexts, current)

    def rollout(self, weights: ArrayLike, contexts: ArrayLike) -> torch.Tensor:
        weights = as_tensor(weights)
        if self.descriptor != "geometric":
            return super().rollout(weights, contexts)
        # the hot path of the policy update: positions in descriptor units relative to the box start are
        # the basis times the raw parameters (no scale, no offset), x and y as contiguous [N, T] blocks
        N = weights.shape[0]
        basis = torch.as_tensor(self.promp.basis, dtype=weights.dtype)
        units = weights.reshape(N, NUM_BASIS, 2).permute(2, 0, 1) @ basis.T  # [2, N, T]
        return self._features(units, as_tensor(contexts).to(weights.dtype), None)

    def _features(self, units: torch.Tensor, contexts: torch.Tensor, current: torch.Tensor | None):
        """The 19 features (module docstring).

        Args:
            units: ``[2, N, T]`` planned rod positions in 0.1 m relative to ``BOX_START``.
            contexts: ``[N, 3]``.
            current: ``[N, T, 3]`` simulated box poses at the knots (``online``), else None.

        Returns:
            ``[N, T, 19]``.
        """
        x, y = units[0], units[1]
        dtype, N, T = units.dtype, units.shape[1], units.shape[2]
        unit_points = BOX_POINTS / DESCRIPTOR_UNIT
        # target box points in descriptor units relative to the start centre: [N, 9, 2]
        relative = torch.cat((contexts.double()[:, :2] / DESCRIPTOR_UNIT, contexts.double()[:, 2:]), dim=1)
        target = box_points(relative, unit_points).to(dtype)
        if current is None:
            start = box_points(torch.zeros(3, dtype=torch.float64), unit_points).to(dtype).expand(N, 9, 2)
            start = start[:, None]  # [N, 1, 9, 2]
        else:
            origin = torch.as_tensor(BOX_START, dtype=torch.float64)
            scale = torch.tensor([DESCRIPTOR_UNIT, DESCRIPTOR_UNIT, 1.0], dtype=torch.float64)
            start = box_points((current.double() - origin) / scale, unit_points).to(dtype)  # [N, T, 9, 2]
        target = target[:, None].expand(N, start.shape[1], 9, 2)
        # feature order: start corners + midpoints, target corners + midpoints, start centre, target centre
        points = torch.cat((start[:, :, :8], target[:, :, :8], start[:, :, 8:], target[:, :, 8:]), dim=2)
        out = torch.empty(N, T, NUM_FEATURES, dtype=dtype)
        # broadcasts over the 18 points straight into the output layout, in chunks of samples whose
        # temporaries stay in cache, with in-place arithmetic: this runs on every policy sample, where
        # per-feature writes into the strided output or whole-batch temporaries are much slower
        for first in range(0, N, _CHUNK):
            part = slice(first, first + _CHUNK)
            dx = x[part, :, None] - points[part, :, :, 0]
            dy = y[part, :, None] - points[part, :, :, 1]
            out[part, :, :18] = dx.mul_(dx).addcmul_(dy, dy).sqrt_()
        out[:, 0, 18] = 0.0
        vx, vy = x[:, 1:] - x[:, :-1], y[:, 1:] - y[:, :-1]
        out[:, 1:, 18] = vx.mul_(vx).addcmul_(vy, vy).div_(KNOT_SPACING**2)
        return out

    # ------------------------------------------------------------------ simulation and metrics
    def simulate(self, trajectories: ArrayLike, mode: str | None = None):
        """Execute planned rod paths ``[N, T, 2]`` (m, world) in ``mode`` (default: the task's) and return
        the :class:`~vigor.tasks.box_pusher.physics.PushResult`."""
        paths = as_tensor(trajectories).detach().double().cpu().numpy()
        execute = simulate_panda if (mode or self.mode) == "panda" else simulate
        return execute(paths, nthread=_simulation_threads())

    def metrics(self, trajectories: ArrayLike, contexts: ArrayLike) -> dict[str, torch.Tensor]:
        result = self.simulate(trajectories)
        return pose_metrics(torch.as_tensor(result.final_pose), contexts)

    def evaluation_bytes_per_sample(self) -> int:
        """The simulation's record of every episode dominates: 52-55 kB per sample measured (1,200 and
        4,800 samples evaluated at once), counted as 64 kB."""
        return 64_000

    def end_effector_path(self, trajectories: ArrayLike) -> torch.Tensor:
        return as_tensor(trajectories)


def pose_metrics(final_poses: torch.Tensor, contexts: ArrayLike) -> dict[str, torch.Tensor]:
    """The task's metrics ``[N]`` of final box poses ``[N, 3]`` in contexts ``[N, 3]``."""
    targets = target_poses(contexts).to(torch.float64)
    final_poses = final_poses.to(torch.float64)
    distance = corner_distance(final_poses, targets)
    return {
        "success_rate": (distance < SUCCESS_DISTANCE).to(torch.float64),
        "distance_to_target": distance,
        "position_error": torch.linalg.vector_norm(final_poses[:, :2] - targets[:, :2], dim=-1),
        "angle_error": (final_poses[:, 2] - targets[:, 2]).abs(),
    }


__all__ = ["BoxPusher", "box_pusher_promp", "corner_distance", "packaged_dataset_path", "pose_metrics"]
