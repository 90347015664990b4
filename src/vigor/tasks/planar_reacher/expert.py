"""The built-in synthetic expert of the Planar Reacher: versatile, successful, human-like demonstrations.

This is what ``vigor train planar-reacher`` uses when no dataset file is given. Every demonstration is made
in three stages, batched over all ``C * N`` demonstrations at once:

1. **Task-space path.** The end effector moves from the start ``(5, 0)`` to target 1 and on to target 2,
   described in polar coordinates ``(r, theta)`` around the base. The rotation ``theta`` goes up to the
   angle of target 1, then sweeps clockwise through the right half-plane down to target 2; ``r`` follows a
   mode-specific profile. Three *modes* (demo ``i`` uses mode ``i % 3``) differ in where the sweep crosses
   the x-axis (close to the base, in between, wide on the right), in how target 1 is approached (pull in
   first vs. a high arc) and in when target 1 is reached. Within a mode, targets, timing and radii are
   jittered a little from ``rng``.
2. **Raw trajectories** (``trajectories``, "as demonstrated"): batched damped-least-squares inverse
   kinematics along the path, starting from the all-zero posture, with a mode-specific null-space posture
   (curl direction of the arm), so the modes also differ in arm configuration.
3. **ProMP weights** (``weights``): the ridge fit of the raw trajectories (``task.promp.fit``), refined by a
   batched Adam optimisation that makes the *rollout* reach both targets with a safety margin while staying
   close to the raw trajectory. The ProMP has only five bases per joint and is pinned to the start for the
   first five steps, so a plain fit cuts corners (a ridge fit of the shipped human demonstrations succeeds
   in only 57 % of them).

So ``weights`` are *not* the plain fit of ``trajectories``. Both succeed with the end effector within about
0.25 of the target centres (radius 0.5), and their mean velocity / acceleration penalties (about 0.015 /
0.003) are close to the human raw demonstrations' (0.011 / 0.0036).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vigor.optim import Adam
from vigor.tasks.base import ExpertDemonstrations
from vigor.tasks.planar_reacher.task import NUM_LINKS, PlanarReacher

START = np.array([float(NUM_LINKS), 0.0])
#: Distance from a target centre below which the optimisation counts a target as reached; the task's
#: radius is 0.5, so every demonstration keeps a margin against small perturbations.
MARGIN_RADIUS = 0.2
#: Safety limits of the path's distance from the base (the modes' radii stay inside them): the stretched arm
#: (5.0) is singular for radial motion, and very close to the base the arm has to fold completely.
MAX_RADIUS = 4.8
MIN_RADIUS = 0.6


@dataclass(frozen=True)
class _Mode:
    """One way of solving the task.

    The approach leg (start -> target 1) and the sweep (target 1 -> target 2) each have a progress
    ``s`` in ``[0, 1]``; on the approach, the radius and the rotation move in their own windows of ``s``.

    Attributes:
        name: for documentation and plots.
        phase_target_1: phase in ``[0, 1]`` of the horizon at which the end effector is at target 1.
        phase_target_2: phase at which it arrives at target 2 (and then holds still).
        radius_window: part of the approach in which the radius shrinks from 5 to target 1's.
        rotation_window: part of the approach in which the arm rotates up to target 1's angle.
        approach_dip: extra pull towards the base in the middle of the approach (>= 0).
        sweep_radius: distance from the base in the middle of the sweep.
        sweep_skew: the sweep's rotation follows ``smoothstep(s) ** sweep_skew`` (< 1 swings down early).
        posture: null-space rest posture of the inverse kinematics (sets the curl of the arm).
    """

    name: str
    phase_target_1: float
    phase_target_2: float
    radius_window: tuple[float, float]
    rotation_window: tuple[float, float]
    approach_dip: float
    sweep_radius: float
    sweep_skew: float
    posture: tuple[float, float, float, float, float]


MODES: tuple[_Mode, ...] = (
    # Close to the base, early: pull in first, then rotate up to target 1 (reached at 36 % of the horizon),
    # swing down right past the base and arrive early at target 2 (78 %); the arm curls up.
    _Mode("tight", 0.36, 0.78, (0.0, 0.7), (0.25, 1.0), 1.2, 0.8, 0.6, (0.0, 0.6, 0.6, 0.6, 0.6)),
    # In between, late: a direct approach reaching target 1 at 62 %, then a late swing; the arm curls the
    # other way.
    _Mode("middle", 0.62, 1.00, (0.0, 1.0), (0.0, 1.0), 0.6, 2.5, 1.5, (0.0, -0.6, -0.6, -0.6, -0.6)),
    # Wide: rotate up with the arm stretched, drop into target 1 (48 %), then a wide sweep on the right.
    _Mode("wide", 0.48, 0.95, (0.45, 1.0), (0.0, 0.7), 0.0, 4.5, 0.9, (0.0, 0.0, 0.0, 0.0, 0.0)),
)
# The parameters were tuned so that on 150 random contexts the mean end-effector paths of any two modes
# are at least 1.4 apart (mean point-wise distance; the versatility threshold is 1.0), about 1.8-2.0 on
# average, on the ProMP rollouts and on the raw trajectories; single demonstrations of different modes are
# at least 1.3 apart, of the same mode at most 0.8.


def planar_expert(
    task: PlanarReacher, contexts: np.ndarray, num_demos: int, rng: np.random.Generator
) -> ExpertDemonstrations:
    """Synthetic, versatile, successful demonstrations of the Planar Reacher.

    Args:
        task: the task (its ProMP defines the weight layout and the number of steps ``T``).
        contexts: ``[C, 4]`` target centres ``[x1, y1, x2, y2]``.
        num_demos: ``N`` demonstrations per context; demo ``i`` uses mode ``i % 3``.
        rng: source of all randomness (same state, contexts and ``num_demos`` -> identical output; the
            jitter is drawn for the whole batch at once, so a context's demos depend on the batch).

    Returns:
        ``weights [C, N, 25]`` refined ProMP parameters and ``trajectories [C, N, T, 5]`` the raw
        inverse-kinematics joint trajectories (before the fit), both float64.
    """
    contexts = np.asarray(contexts, dtype=np.float64)
    task.validate_contexts(contexts)
    if num_demos < 1:
        raise ValueError(f"num_demos must be positive, got {num_demos}")
    num_contexts, num_steps = contexts.shape[0], task.num_steps
    modes = np.arange(num_demos) % len(MODES)
    batch_contexts = np.repeat(contexts, num_demos, axis=0)  # [B, 4], context-major
    batch_modes = np.tile(modes, num_contexts)  # [B]

    paths = _task_space_paths(batch_contexts, batch_modes, num_steps, rng)  # [B, T, 2]
    raw = _inverse_kinematics(paths, batch_modes)  # [B, T, 5]
    weights = _refine_weights(task, raw, batch_contexts)  # [B, 25]
    return ExpertDemonstrations(
        weights=weights.reshape(num_contexts, num_demos, task.promp.num_params),
        trajectories=raw.reshape(num_contexts, num_demos, num_steps, NUM_LINKS),
    )


# ---------------------------------------------------------------------------------------------- paths
def _smoothstep(s: np.ndarray) -> np.ndarray:
    """Quintic ease ``[0, 1] -> [0, 1]`` with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def _bump(s: np.ndarray) -> np.ndarray:
    """Smooth bump on ``[0, 1]``: 0 with zero slope at the ends, 1 at ``s = 0.5``, flat-topped."""
    s = np.clip(s, 0.0, 1.0)
    inner = 16.0 * s**2 * (1.0 - s) ** 2
    # 2f - f^2 flattens the top (the path stays near the mode's radius longer) and keeps zero end slopes.
    return inner * (2.0 - inner)


def _gentle_bump(s: np.ndarray) -> np.ndarray:
    """Bump on ``[0, 1]`` (1 at ``s = 0.5``) with zero slope *and* curvature at the ends: used where the arm
    starts stretched, whose radial motion must start slowly (it needs bending ~ sqrt of the inward step)."""
    ease = _smoothstep(s)
    return 4.0 * ease * (1.0 - ease)


def _window(s: np.ndarray, window: np.ndarray) -> np.ndarray:
    """``smoothstep`` of ``s [B, T]`` rescaled to per-demo windows ``[B, 2]`` (0 before, 1 after)."""
    start, end = window[:, :1], window[:, 1:]
    return _smoothstep((s - start) / (end - start))


def _task_space_paths(
    contexts: np.ndarray, modes: np.ndarray, num_steps: int, rng: np.random.Generator
) -> np.ndarray:
    """End-effector paths ``[B, T, 2]`` for contexts ``[B, 4]`` and mode indices ``[B]``."""
    size = contexts.shape[0]
    # Per-demo variation within a mode; all draws are made in one fixed order so the output only depends on
    # the generator's state.
    target_jitter = np.clip(0.06 * rng.standard_normal((size, 2, 2)), -0.12, 0.12)
    phase_jitter = rng.uniform(-0.02, 0.02, size)
    window_jitter = rng.uniform(-0.03, 0.03, (size, 2, 2))
    dip_jitter = rng.uniform(0.85, 1.15, size)
    sweep_jitter = rng.uniform(-0.15, 0.15, size)
    skew_jitter = rng.uniform(0.9, 1.1, size)

    targets = contexts.reshape(size, 2, 2) + target_jitter
    radius = np.linalg.norm(targets, axis=-1)  # [B, 2]
    angle = np.arctan2(targets[..., 1], targets[..., 0])  # [B, 2]
    # The sweep from target 1 down to target 2 always goes clockwise through the right half-plane, like the
    # human demonstrations; unwrap target 2's angle to lie below target 1's.
    angle_2 = np.where(angle[:, 1] > angle[:, 0], angle[:, 1] - 2 * np.pi, angle[:, 1])
    angle_1, radius_1, radius_2 = angle[:, :1], radius[:, :1], radius[:, 1:]
    angle_2 = angle_2[:, None]

    phase_1 = np.array([m.phase_target_1 for m in MODES])[modes, None] + phase_jitter[:, None]
    phase_2 = np.minimum(
        np.array([m.phase_target_2 for m in MODES])[modes, None] + phase_jitter[:, None], 1.0
    )
    windows = np.array([[m.radius_window, m.rotation_window] for m in MODES])[modes] + window_jitter
    windows = windows.clip(0.0, 1.0)
    dip = np.array([m.approach_dip for m in MODES])[modes, None] * dip_jitter[:, None]
    sweep_radius = np.array([m.sweep_radius for m in MODES])[modes, None] + sweep_jitter[:, None]
    sweep_skew = np.array([m.sweep_skew for m in MODES])[modes, None] * skew_jitter[:, None]

    phase = np.linspace(0.0, 1.0, num_steps)[None, :]  # [1, T]
    s1 = (phase / phase_1).clip(0.0, 1.0)  # progress of the approach leg, [B, T]
    s2 = ((phase - phase_1) / (phase_2 - phase_1)).clip(0.0, 1.0)  # progress of the sweep

    # Approach: radius from 5 to target 1's and rotation up to its angle, each in the mode's window, plus a
    # dip towards the base. Everything starts with zero velocity and acceleration (the arm starts
    # stretched, see _gentle_bump), and r <= 5 by construction.
    r_a = START[0] + (radius_1 - START[0]) * _window(s1, windows[:, 0]) - dip * _gentle_bump(s1)
    theta_a = angle_1 * _window(s1, windows[:, 1])
    # Sweep: rotate down to target 2 (mode-specific skew of the timing), passing the mode's sweep radius.
    theta_s = angle_1 + (angle_2 - angle_1) * _smoothstep(s2) ** sweep_skew
    r_line = radius_1 + (radius_2 - radius_1) * _smoothstep(s2)
    r_s = r_line + (sweep_radius - 0.5 * (radius_1 + radius_2)) * _bump(s2)

    first = phase <= phase_1
    theta = np.where(first, theta_a, theta_s)
    # The clips are a safety net for extreme contexts only (r_a <= 5 by construction and must start at 5).
    r = np.where(first, r_a, r_s.clip(None, MAX_RADIUS)).clip(MIN_RADIUS, None)
    return np.stack((r * np.cos(theta), r * np.sin(theta)), axis=-1)


# ------------------------------------------------------------------------------------------------- IK
def _kinematics(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End effector ``[B, 2]`` and Jacobian ``[B, 2, 5]`` of relative joint angles ``[B, 5]``."""
    absolute = np.cumsum(angles, axis=-1)
    cos, sin = np.cos(absolute), np.sin(absolute)
    end = np.stack((cos.sum(-1), sin.sum(-1)), axis=-1)
    # Joint j moves every link from j on: d(end)/dq_j = sum_{i >= j} (-sin_i, cos_i).
    jac_x = -np.cumsum(sin[:, ::-1], axis=-1)[:, ::-1]
    jac_y = np.cumsum(cos[:, ::-1], axis=-1)[:, ::-1]
    return end, np.stack((jac_x, jac_y), axis=1)


def _inverse_kinematics(
    paths: np.ndarray,
    modes: np.ndarray,
    iterations: int = 12,
    damping: float = 0.05,
    posture_gain: float = 0.1,
) -> np.ndarray:
    """Joint trajectories ``[B, T, 5]`` that follow end-effector paths ``[B, T, 2]``.

    Damped least squares, warm-started from the previous step, with a null-space pull towards the mode's
    rest posture (it moves the arm only in directions that leave the end effector where it is).
    """
    size, num_steps = paths.shape[:2]
    posture = np.array([m.posture for m in MODES])[modes]  # [B, 5]
    # Joint 1 only orients the arm (the end effector fixes it), so the posture shapes joints 2-5 only.
    posture_weight = np.array([0.0, 1.0, 1.0, 1.0, 1.0])
    # Ramp the posture pull in: at the stretched start a full pull makes the arm jerk.
    ramp = _smoothstep(np.linspace(0.0, 1.0, num_steps) / 0.3)
    angles = np.zeros((size, NUM_LINKS))
    out = np.zeros((size, num_steps, NUM_LINKS))
    eye = np.eye(2)
    for t in range(1, num_steps):
        for _ in range(iterations):
            end, jac = _kinematics(angles)
            error = paths[:, t] - end
            # Limit the task-space step so the linearisation stays valid far from the goal.
            norm = np.linalg.norm(error, axis=-1, keepdims=True)
            error = error * np.minimum(1.0, 0.5 / np.maximum(norm, 1e-12))
            gram = jac @ jac.transpose(0, 2, 1) + damping**2 * eye  # [B, 2, 2]
            pinv = jac.transpose(0, 2, 1) @ np.linalg.inv(gram)  # [B, 5, 2]
            null = np.eye(NUM_LINKS) - pinv @ jac  # [B, 5, 5]
            pull = posture_gain * ramp[t] * posture_weight * (posture - angles)
            step = (pinv @ error[..., None])[..., 0] + (null @ pull[..., None])[..., 0]
            angles = angles + step
        out[:, t] = angles
    return out


# --------------------------------------------------------------------------------------------- weights
def _refine_weights(
    task: PlanarReacher,
    raw: np.ndarray,
    contexts: np.ndarray,
    steps: int = 100,
    lr: float = 0.02,
    temperature: float = 0.05,
) -> np.ndarray:
    """ProMP parameters ``[B, D]`` whose rollouts reach both targets, starting from the fit of ``raw``.

    Adam on ``10 * miss + 0.1 * tracking`` per demonstration, where ``miss`` is the squared hinge of the
    (soft-)closest distance to target 1 and the final distance to target 2 beyond ``MARGIN_RADIUS`` and
    ``tracking`` the mean squared joint deviation from the raw trajectory (it keeps the mode's shape). Every
    demonstration has its own loss term and Adam is element-wise, so demonstrations do not interact.
    Adam is the project's (:class:`vigor.optim.Adam`, torch's update rule without importing ``torch.optim``,
    whose ``torch._dynamo`` costs over a second on first use), with the gradient written into its buffer.
    """
    params = torch.tensor(task.promp.fit(raw, ridge=1e-6), dtype=torch.float64, requires_grad=True)
    raw_t = torch.as_tensor(raw, dtype=torch.float64)
    contexts_t = torch.as_tensor(contexts, dtype=torch.float64)
    grad = torch.zeros_like(params)  # [B, D], filled before every step
    adam = Adam(params, lr, grad=grad)
    for _ in range(steps):
        angles = task.trajectories(params)  # [B, T, 5]
        distances = task.target_distances(angles, contexts_t)  # [B, T, 2]
        # Soft minimum over time of the distance to target 1 (it may be reached at any step).
        closest_1 = -temperature * torch.logsumexp(-distances[..., 0] / temperature, dim=1)
        miss = (
            torch.relu(closest_1 - MARGIN_RADIUS) ** 2 + torch.relu(distances[:, -1, 1] - MARGIN_RADIUS) ** 2
        )
        tracking = ((angles - raw_t) ** 2).mean(dim=(1, 2))
        (step_grad,) = torch.autograd.grad((10.0 * miss + 0.1 * tracking).sum(), params)
        grad.copy_(step_grad)
        adam.step()  # updates ``params`` in place (it is Adam's flat buffer)
    return params.detach().numpy().copy()
