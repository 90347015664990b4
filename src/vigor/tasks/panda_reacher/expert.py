"""The built-in synthetic expert of the Panda Reacher: versatile, successful, smooth demonstrations.

This is what ``vigor train panda-reacher`` uses when no dataset file is given (the original Panda data is not
shipped). Every demonstration is made in three stages, batched over all ``C * N`` demonstrations at once:

1. **Task-space path.** The grasp target moves from its start position (in front of and low, about
   (0.57, 0, 0.18)) through a mode-specific *approach via-point* to target 1, rests there around the
   middle of the motion, then moves through a mode-specific *transfer via-point* to target 2 and stays
   there. The path is a Catmull-Rom (C1 cubic Hermite) spline through these keyframes, at rest at the start,
   at target 1 and at the end. Three *modes* (demo ``i`` uses mode ``i % 3``, :func:`mode_labels`) differ
   in the via-points and in the timing: *over the top* (up and back over the arm, dropping onto target 1
   from above, then straight down to target 2), *from the left* (a swing out to the left and up from below
   onto target 1, then a detour out in front on the way down to target 2) and *high arc* (in from the front
   right onto target 1, then a high arc over the right side down into target 2). Within a mode, via-points,
   timing and the aim point inside each target (within 0.014 m of the centre) are jittered from ``rng``.
2. **Raw trajectories** (``trajectories``, "as demonstrated"): batched damped-least-squares inverse
   kinematics of joints 1-6 along the path on :mod:`.kinematics`, warm-started from the
   previous step, with a null-space pull towards the start posture (it keeps the elbow up and the wrist
   down) and the joints clamped 0.05 rad inside their limits.
3. **ProMP weights** (``weights``): the ridge fit of the raw trajectories (``task.promp.fit``), plus three
   Gauss-Newton corrections that make the *rollout* pass through the aim points (the fit alone cuts the
   corners at the targets by up to 3.5 cm, more than the 3 cm margin). Every demonstration is then checked,
   raw trajectory and rollout: it must come within ``MARGIN_RADIUS`` of target 1 at some step and end
   within it of target 2, stay ``ROLLOUT_LIMIT_MARGIN`` inside the joint limits and be smooth. The ones
   that fail are drawn again with a new jitter (not needed on the task's context box, including its
   corners; after ``MAX_ATTEMPTS`` a ``ExpertFailure`` is raised).

Both ``trajectories`` and the rollouts of ``weights`` succeed. Their per-step means over joints of the
squared velocity and acceleration stay below the maxima of the original (human) Panda data (0.055 and
0.0098 per step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vigor.promp import ProMP
from vigor.tasks.base import ExpertDemonstrations, ExpertFailure, Task
from vigor.tasks.panda_reacher.kinematics import (
    JOINT_LIMITS,
    NUM_JOINTS,
    START_POSITION,
    grasp_target,
    grasp_target_and_jacobian,
)
from vigor.tasks.panda_reacher.task import TARGET_RADIUS

#: Distance from a target centre within which the ProMP rollout of every demonstration must come (0.6 of
#: the radius), so demonstrations keep a margin against small perturbations.
MARGIN_RADIUS = 0.6 * TARGET_RADIUS
#: Inverse kinematics keeps the joints this far (rad) inside their limits; the rollouts must stay within
#: ``ROLLOUT_LIMIT_MARGIN``.
IK_LIMIT_MARGIN = 0.05
ROLLOUT_LIMIT_MARGIN = 0.02
#: Upper bounds on the per-step mean over joints of (dq)^2 and (d^2 q)^2: the maxima of the original data.
MAX_VELOCITY_FEATURE = 0.055
MAX_ACCELERATION_FEATURE = 0.0098
MAX_ATTEMPTS = 8


@dataclass(frozen=True)
class _Mode:
    """One way of solving the task. Offsets are in metres, phases in ``[0, 1]`` of the horizon.

    Attributes:
        name: for documentation and plots.
        approach_via: offset of the approach via-point from target 1.
        approach_phase: phase at which the path passes the approach via-point.
        phase_target_1: phase at which the grasp target arrives at target 1.
        dwell: how long it rests there (phase units).
        transfer_via: offset of the transfer via-point from the midpoint of the two targets.
        transfer_phase: phase of the transfer via-point.
        phase_target_2: phase at which it arrives at target 2 (then it stays).
    """

    name: str
    approach_via: tuple[float, float, float]
    approach_phase: float
    phase_target_1: float
    dwell: float
    transfer_via: tuple[float, float, float]
    transfer_phase: float
    phase_target_2: float


MODES: tuple[_Mode, ...] = (
    _Mode("over the top", (-0.15, -0.08, 0.25), 0.26, 0.40, 0.06, (0.02, 0.0, 0.0), 0.60, 0.76),
    _Mode("from the left", (0.0, 0.30, -0.15), 0.29, 0.47, 0.06, (0.25, 0.0, -0.02), 0.66, 0.81),
    _Mode("high arc", (0.12, -0.12, 0.0), 0.26, 0.43, 0.05, (0.0, -0.30, 0.28), 0.66, 0.86),
)
# Tuned on 40 random contexts (seed 0): the mean rollout paths of any two modes are at least 0.136 m apart
# (mean point-wise distance; the task's versatility threshold is 0.1), 0.15-0.18 on average; single demos
# of the same mode are at most 0.05 apart, of different modes at least 0.12. All 64 corners of the context
# box succeed at the first draw. Per-step means over joints of (dq)^2 / (d^2 q)^2 stay below 0.025 / 0.005
# (averages about 0.001 / 0.0002).

#: Phase until which the grasp target rests at its start: the ProMP's two zero bases pin the rollout to
#: the start for roughly the first tenth of the motion.
START_REST = 0.08


def mode_labels(num_demos: int) -> np.ndarray:
    """Mode index ``[num_demos]`` of each demonstration of a context (demo ``i`` has mode ``i % 3``)."""
    return np.arange(num_demos) % len(MODES)


def panda_expert(
    task: Task, contexts: np.ndarray, num_demos: int, rng: np.random.Generator
) -> ExpertDemonstrations:
    """Synthetic, versatile, successful demonstrations of the Panda Reacher.

    Args:
        task: the task (its ProMP defines the weight layout and the number of steps ``T``).
        contexts: ``[C, 6]`` target centres ``[x1, y1, z1, x2, y2, z2]`` (m).
        num_demos: ``N`` demonstrations per context; demo ``i`` uses mode ``i % 3`` (:func:`mode_labels`).
        rng: source of all randomness (same state, contexts and ``num_demos`` -> identical output; the
            jitter is drawn for the whole batch at once, so a context's demos depend on the batch).

    Returns:
        ``weights [C, N, 48]`` ridge-fit ProMP parameters and ``trajectories [C, N, T, 6]`` the raw
        inverse-kinematics joint trajectories (before the fit), both float64.

    Raises:
        ExpertFailure: when some demonstration still fails after ``MAX_ATTEMPTS`` draws (contexts far
            outside the task's distribution).
    """
    contexts = np.asarray(contexts, dtype=np.float64)
    task.validate_contexts(contexts)
    if num_demos < 1:
        raise ValueError(f"num_demos must be positive, got {num_demos}")
    num_contexts, num_steps = contexts.shape[0], task.num_steps
    batch_contexts = np.repeat(contexts, num_demos, axis=0)  # [B, 6], context-major
    batch_modes = np.tile(mode_labels(num_demos), num_contexts)  # [B]
    size = batch_contexts.shape[0]

    raw = np.zeros((size, num_steps, NUM_JOINTS))
    weights = np.zeros((size, task.promp.num_params))
    todo = np.arange(size)
    for _ in range(MAX_ATTEMPTS):
        paths, aims = _task_space_paths(batch_contexts[todo], batch_modes[todo], num_steps, rng)
        raw[todo] = _inverse_kinematics(paths)
        weights[todo] = _correct_weights(task.promp, task.promp.fit(raw[todo], ridge=1e-6), aims)
        ok = _acceptable(task.promp.rollout(weights[todo]), batch_contexts[todo]) & _acceptable(
            raw[todo], batch_contexts[todo]
        )
        todo = todo[~ok]
        if todo.size == 0:
            break
    else:
        raise ExpertFailure(
            f"the synthetic Panda expert failed on {todo.size} of {size} demonstrations "
            f"(contexts {np.unique(todo // num_demos).tolist()})"
        )
    return ExpertDemonstrations(
        weights=weights.reshape(num_contexts, num_demos, task.promp.num_params),
        trajectories=raw.reshape(num_contexts, num_demos, num_steps, NUM_JOINTS),
    )


# ---------------------------------------------------------------------------------------------- paths
def _hermite(phase: np.ndarray, knots: np.ndarray, points: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Cubic Hermite spline ``[B, T, 3]`` at ``phase [T]`` through ``points [B, K, 3]`` at ``knots [B, K]``
    (increasing, ``knots[:, 0] = 0``, ``knots[:, -1] = 1``) with ``tangents [B, K, 3]`` (per unit phase)."""
    size = knots.shape[0]
    segment = (phase[None, :, None] >= knots[:, None, 1:-1]).sum(-1)  # [B, T] in 0..K-2
    rows = np.arange(size)[:, None]
    t0, t1 = knots[rows, segment], knots[rows, segment + 1]
    h = t1 - t0
    s = ((phase[None, :] - t0) / h)[..., None]  # [B, T, 1]
    p0, p1 = points[rows, segment], points[rows, segment + 1]
    m0, m1 = tangents[rows, segment] * h[..., None], tangents[rows, segment + 1] * h[..., None]
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1


def _task_space_paths(
    contexts: np.ndarray, modes: np.ndarray, num_steps: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp-target paths ``[B, T, 3]`` for contexts ``[B, 6]`` and mode indices ``[B]``, and the aim
    points ``[B, 2, 3]`` inside the two targets that they pass through."""
    size = contexts.shape[0]
    # Per-demo variation within a mode; all draws are made in one fixed order so the output only depends on
    # the generator's state. Aim points stay well inside the targets (MARGIN_RADIUS is 0.03).
    aim_jitter = rng.uniform(-0.008, 0.008, (size, 2, 3))
    via_jitter = rng.uniform(-0.03, 0.03, (size, 2, 3))
    phase_jitter = rng.uniform(-0.02, 0.02, (size, 5))

    start = grasp_target(START_POSITION).numpy()
    target_1 = contexts[:, :3] + aim_jitter[:, 0]
    target_2 = contexts[:, 3:] + aim_jitter[:, 1]

    def field(name: str) -> np.ndarray:
        """The modes' attribute ``name`` per demonstration, ``[B, ...]``."""
        return np.array([getattr(m, name) for m in MODES])[modes]

    approach = target_1 + field("approach_via") + via_jitter[:, 0]
    transfer = 0.5 * (target_1 + target_2) + field("transfer_via") + via_jitter[:, 1]

    arrive_1 = field("phase_target_1") + phase_jitter[:, 0]
    knots = np.stack(
        (
            np.zeros(size),
            np.full(size, START_REST),
            field("approach_phase") + phase_jitter[:, 1],
            arrive_1,
            arrive_1 + field("dwell") + phase_jitter[:, 2].clip(-0.01, 0.01),
            field("transfer_phase") + phase_jitter[:, 3],
            np.minimum(field("phase_target_2") + phase_jitter[:, 4], 0.95),
            np.ones(size),
        ),
        axis=1,
    )  # [B, 8]
    points = np.stack(
        (
            np.broadcast_to(start, (size, 3)),
            np.broadcast_to(start, (size, 3)),
            approach,
            target_1,
            target_1,
            transfer,
            target_2,
            target_2,
        ),
        axis=1,
    )  # [B, 8, 3]
    # Catmull-Rom tangents at the via-points; at rest (zero tangent) at the start, at target 1 and at the end.
    tangents = np.zeros_like(points)
    for k in (2, 5):
        tangents[:, k] = (points[:, k + 1] - points[:, k - 1]) / (knots[:, k + 1] - knots[:, k - 1])[:, None]
    paths = _hermite(np.linspace(0.0, 1.0, num_steps), knots, points, tangents)
    return paths, np.stack((target_1, target_2), axis=1)


# ------------------------------------------------------------------------------------------------- IK
def _inverse_kinematics(
    paths: np.ndarray, iterations: int = 8, damping: float = 0.02, posture_gain: float = 0.2
) -> np.ndarray:
    """Joint trajectories ``[B, T, 6]`` whose grasp target follows ``paths [B, T, 3]``, from the start.

    Damped least squares, warm-started from the previous step, with a null-space pull towards the start
    posture (the arm is redundant by three degrees of freedom for a position target) and the joints clamped
    ``IK_LIMIT_MARGIN`` inside their limits.
    """
    size, num_steps = paths.shape[:2]
    targets = torch.as_tensor(paths, dtype=torch.float64)
    rest = torch.as_tensor(START_POSITION, dtype=torch.float64)
    limits = torch.as_tensor(JOINT_LIMITS, dtype=torch.float64)
    low, high = limits[:, 0] + IK_LIMIT_MARGIN, limits[:, 1] - IK_LIMIT_MARGIN
    angles = rest.expand(size, NUM_JOINTS).clone()
    out = torch.empty(size, num_steps, NUM_JOINTS, dtype=torch.float64)
    out[:, 0] = angles
    eye3, eye6 = torch.eye(3, dtype=torch.float64), torch.eye(NUM_JOINTS, dtype=torch.float64)
    for t in range(1, num_steps):
        for _ in range(iterations):
            position, jac = grasp_target_and_jacobian(angles)
            error = targets[:, t] - position
            # Limit the task-space step so the linearisation stays valid.
            norm = torch.linalg.vector_norm(error, dim=-1, keepdim=True)
            error = error * torch.clamp(0.1 / norm.clamp_min(1e-12), max=1.0)
            jac_t = jac.transpose(-1, -2)
            pinv = jac_t @ torch.linalg.inv(jac @ jac_t + damping**2 * eye3)  # [B, 6, 3]
            null = eye6 - pinv @ jac
            pull = posture_gain * (rest - angles)
            step = (pinv @ error[..., None] + null @ pull[..., None])[..., 0]
            angles = torch.clamp(angles + step, low, high)
        out[:, t] = angles
    return out.numpy()


# --------------------------------------------------------------------------------------------- weights
def _damped_pseudo_inverse_step(q: torch.Tensor, goal: torch.Tensor, damping: float = 0.02) -> torch.Tensor:
    """Joint step ``[B, 6]`` that moves the grasp target of ``q [B, 6]`` towards ``goal [B, 3]``."""
    position, jac = grasp_target_and_jacobian(q)
    jac_t = jac.transpose(-1, -2)
    gram = jac @ jac_t + damping**2 * torch.eye(3, dtype=q.dtype)
    return (jac_t @ torch.linalg.solve(gram, (goal - position)[..., None]))[..., 0]


def _correct_weights(promp: ProMP, weights: np.ndarray, aims: np.ndarray, iterations: int = 3) -> np.ndarray:
    """ProMP parameters ``[B, D]`` corrected so that their rollouts pass through the aim points.

    The ridge fit smooths the raw trajectory and so cuts the corners at the targets by up to 3.5 cm. A few
    Gauss-Newton steps fix that: the rollout's misses at its closest approach to aim point 1 and at the
    last step (aim point 2) are mapped to joint offsets by the damped pseudo-inverse of the Jacobian, spread
    in time by a Gaussian bump around the closest approach (sd 0.06 in phase) and a ramp over the last third
    respectively, and the fit of that offset trajectory is added to the weights.
    """
    phase = np.linspace(0.0, 1.0, promp.num_steps)
    rows = np.arange(weights.shape[0])
    goals = torch.as_tensor(aims, dtype=torch.float64)
    ramp = _smoothstep((phase - 0.65) / 0.35)  # [T]
    for _ in range(iterations):
        rollout = torch.as_tensor(promp.rollout(weights))  # [B, T, 6]
        closest = torch.linalg.vector_norm(grasp_target(rollout) - goals[:, None, 0], dim=-1).argmin(dim=1)
        step_1 = _damped_pseudo_inverse_step(rollout[rows, closest], goals[:, 0]).numpy()
        step_2 = _damped_pseudo_inverse_step(rollout[:, -1], goals[:, 1]).numpy()
        bump = np.exp(-((phase[None, :] - phase[closest.numpy(), None]) ** 2) / (2 * 0.06**2))  # [B, T]
        offsets = bump[..., None] * step_1[:, None] + ramp[None, :, None] * step_2[:, None]
        weights = weights + promp.fit(offsets + promp.start_position, ridge=1e-6)
    return weights


def _smoothstep(s: np.ndarray) -> np.ndarray:
    """Quintic ease ``[0, 1] -> [0, 1]`` with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


# -------------------------------------------------------------------------------------------- checks
def _acceptable(trajectories: np.ndarray, contexts: np.ndarray) -> np.ndarray:
    """Per demonstration ``[B]`` (bool): reaches target 1 and ends in target 2 within ``MARGIN_RADIUS``,
    stays ``ROLLOUT_LIMIT_MARGIN`` inside the joint limits, and is smooth (per-step features below the
    original data's maxima)."""
    positions = grasp_target(trajectories).numpy()  # [B, T, 3]
    distance_1 = np.linalg.norm(positions - contexts[:, None, :3], axis=-1).min(axis=1)
    distance_2 = np.linalg.norm(positions[:, -1] - contexts[:, 3:], axis=-1)
    inside = (
        (trajectories >= JOINT_LIMITS[:, 0] + ROLLOUT_LIMIT_MARGIN)
        & (trajectories <= JOINT_LIMITS[:, 1] - ROLLOUT_LIMIT_MARGIN)
    ).all(axis=(1, 2))
    velocity = (np.diff(trajectories, axis=1) ** 2).mean(axis=-1).max(axis=1)
    acceleration = (np.diff(trajectories, n=2, axis=1) ** 2).mean(axis=-1).max(axis=1)
    return (
        (distance_1 <= MARGIN_RADIUS)
        & (distance_2 <= MARGIN_RADIUS)
        & inside
        & (velocity <= MAX_VELOCITY_FEATURE)
        & (acceleration <= MAX_ACCELERATION_FEATURE)
    )


__all__ = ["MARGIN_RADIUS", "MODES", "mode_labels", "panda_expert"]
