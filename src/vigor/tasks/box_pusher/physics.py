"""Simulating planned rod paths in the Box Pusher's ``stage`` scene (``scene.py``).

A planned path is ``T`` rod positions ``(x, y)`` (the knots, in the scene's world frame) spread evenly over
``duration`` seconds: knot ``k`` is the target at ``t_k = k * duration / (T - 1)``, so knot 0 is the start
and knot ``T - 1`` the end of the push. Between knots the path is interpolated (a not-a-knot cubic spline
by default, or linearly), and the stage servo is given the interpolated position and velocity as its
targets: one target per control interval of ``control_period`` physics steps, taken at the interval's
midpoint (sampling at its start would make the rod lag the plan by half an interval, a bias that changes
with the timestep). After the push the servo holds the last knot with zero velocity for ``settle`` seconds
so that the box comes to rest; the final box pose is read at the end of that phase.

The rod starts at rest at the planned start unless that start overlaps the box: it then starts at the
nearest point of the box's footprint grown by the rod radius plus 1 mm (``resolve_start``), so that the
first contact is not an interpenetration that MuJoCo would resolve with an arbitrary impulse. The planned
path itself is not changed: if its first knots stay inside the box, the servo presses the rod against the
box and pushes it away, as a real compliant robot commanded into the box would.

The box starts at rest at ``scene.BOX_START`` (sunk into the table to its contact equilibrium, found once
per model). Its pose is reported as centre ``x, y`` and yaw, the yaw measured from the start (whose yaw is
``BOX_START[2]`` = 0) and continuous: the planar box's hinge angle, or for the free box the quaternion's
yaw unwrapped over the knots and the settling phase, so that a box turned by more than pi reports it.

Batched simulation runs on ``mujoco.batch.Batch`` (default), ``mujoco.rollout`` or a thread pool of
``MjData`` (``physics_backends.py``); every backend gives bit-identical results for any thread count and
batch composition (the servo targets are computed without BLAS for this, see ``_Schedule``).

Default settings (``PushSettings()``, ``scene.PhysicsOptions()``): a 2 ms step, Newton solver, elliptic
cones, impratio 3, tolerance 1e-10, Euler integrator (fancy_gym's values), servo targets every step,
cubic interpolation, 2.5 s push + 0.5 s settling. Of the settings whose final box poses match a
finer-step reference within the tolerances of the convergence study (``convergence.py``, run in full by
``benchmarks/box_pusher_physics.py``), they take the fewest physics steps per episode.

The same plans executed by the Panda arm through inverse kinematics (``mode="panda"``) are in
``panda_execution.py``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np
from scipy.interpolate import CubicSpline

from vigor.tasks.box_pusher.physics_backends import RUNNERS
from vigor.tasks.box_pusher.scene import (
    BOX_HALF_SIZE,
    BOX_START,
    ROD_RADIUS,
    PhysicsOptions,
    build_model,
)

#: Gap left between the rod and the box when a planned start inside the box is moved out of it, m.
START_CLEARANCE = 0.001
#: Names of the stepping backends of ``simulate`` (``physics_backends.py``).
BACKENDS = tuple(RUNNERS)


@dataclass(frozen=True)
class PushSettings:
    """How a planned path is executed.

    Attributes:
        options: MuJoCo options of the scene (timestep, solver, cone, ...).
        control_period: physics steps per servo target (zero-order hold of the interpolated plan).
        duration: seconds from the first to the last knot; 2.5 s gives pushes of 20-40 cm a peak speed
            of 0.15-0.3 m/s, a calm hand-guided push.
        settle: seconds the last knot is held after the push (the box slides to rest within 0.1 s).
        interpolation: ``"cubic"`` (not-a-knot spline: continuous velocity targets) or ``"linear"``.
    """

    options: PhysicsOptions = field(default_factory=PhysicsOptions)
    control_period: int = 1
    duration: float = 2.5
    settle: float = 0.5
    interpolation: str = "cubic"

    def __post_init__(self) -> None:
        if self.interpolation not in ("cubic", "linear"):
            raise ValueError(f"unknown interpolation {self.interpolation!r}; choose 'cubic' or 'linear'")
        if self.control_period < 1:
            raise ValueError("control_period must be at least 1 physics step")
        for name in ("duration", "settle"):
            _steps(getattr(self, name), self.options.timestep * self.control_period, name)

    @property
    def control_dt(self) -> float:
        """Seconds per servo target."""
        return self.options.timestep * self.control_period


def _steps(seconds: float, dt: float, what: str) -> int:
    """``seconds / dt`` as an integer; a ``ValueError`` when ``dt`` does not divide it."""
    count = round(seconds / dt)
    if count < 1 or abs(count * dt - seconds) > 1e-9:
        raise ValueError(f"{what} {seconds} s is not a positive multiple of the control interval {dt} s")
    return count


@dataclass
class PushResult:
    """What ``simulate`` returns for ``N`` paths of ``T`` knots.

    Attributes:
        final_pose: ``[N, 3]`` box centre ``x, y`` (m) and yaw (rad, unwrapped from the start) at the end
            of the settling phase.
        rod_path: ``[N, T, 2]`` executed rod positions at the knot times (knot 0: where the rod started).
        box_path: ``[N, T, 3]`` box pose at the knot times.
        start: ``[N, 2]`` where the rod started (the planned start unless it overlapped the box).
        start_adjusted: ``[N]`` whether the planned start overlapped the box and was moved out of it.
        final_tilt: ``[N]`` angle (rad) between the box's and the world's z axes at the end: 0 for the
            planar box, about 0 for the free box unless it tipped over.
    """

    final_pose: np.ndarray
    rod_path: np.ndarray
    box_path: np.ndarray
    start: np.ndarray
    start_adjusted: np.ndarray
    final_tilt: np.ndarray


def resolve_start(points: np.ndarray, box_pose: np.ndarray = BOX_START) -> tuple[np.ndarray, np.ndarray]:
    """Move rod start positions out of the box.

    The rod (radius ``ROD_RADIUS``) overlaps the box when its centre is closer than the radius plus
    ``START_CLEARANCE`` to the box's footprint rectangle. Such a point is moved to the nearest point of
    that grown footprint (a rectangle with rounded corners): straight out through the nearest face when it
    lies inside the rectangle, else away from the nearest point of the rectangle. A point equally near
    several faces (the centre) leaves through the first of -x, +x, -y, +y: the face towards the robot.

    Args:
        points: ``[N, 2]`` planned start positions; box_pose: ``(x, y, yaw)`` of the box.

    Returns:
        ``(start [N, 2], adjusted [N] bool)``.
    """
    points = np.asarray(points, dtype=np.float64)
    cos, sin = math.cos(box_pose[2]), math.sin(box_pose[2])
    rotation = np.array([[cos, -sin], [sin, cos]])  # box frame -> world
    local = (points - box_pose[:2]) @ rotation  # world -> box frame (row vectors)
    half = BOX_HALF_SIZE[:2]
    reach = ROD_RADIUS + START_CLEARANCE
    nearest = np.clip(local, -half, half)
    offset = local - nearest
    distance = np.linalg.norm(offset, axis=1)
    adjusted = distance < reach
    moved = local.copy()
    outside = adjusted & (distance > 0.0)
    moved[outside] = nearest[outside] + reach * offset[outside] / distance[outside, None]
    inside = adjusted & (distance == 0.0)
    if inside.any():
        p = local[inside]
        to_face = np.stack((half[0] + p[:, 0], half[0] - p[:, 0], half[1] + p[:, 1], half[1] - p[:, 1]), 1)
        face = np.argmin(to_face, axis=1)
        axis, sign = face // 2, np.where(face % 2 == 0, -1.0, 1.0)
        rows = np.arange(len(p))
        p[rows, axis] = sign * (half[axis] + reach)
        moved[inside] = p
    return box_pose[:2] + moved @ rotation.T, adjusted


@dataclass(frozen=True)
class _Scene:
    """A compiled stage model and where its state lives.

    Attributes:
        model: the model; qpos0: ``[nq]`` start state with the box at rest (its contact equilibrium on the
            table, found once so that no episode starts with the box dropping into the soft contact) and
            the rod at the origin; rod: the rod's ``qpos`` slice (x, y); box_joints: the box's joint kind.
    """

    model: mujoco.MjModel
    qpos0: np.ndarray
    rod: slice
    box_joints: str

    def box_pose(self, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box centre ``x, y`` and yaw ``[..., 3]`` (yaw wrapped to ``(-pi, pi]`` for the free box) and the
        tilt ``[...]`` (rad) of states ``qpos [..., nq]``."""
        if self.box_joints == "planar":  # slides from the start centre, hinge = yaw, never tilted
            pose = qpos[..., [0, 1, 3]] + [BOX_START[0], BOX_START[1], 0.0]
            return pose, np.zeros(qpos.shape[:-1])
        quat = qpos[..., 3:7]
        tilt = 2.0 * np.arcsin(np.clip(np.hypot(quat[..., 1], quat[..., 2]), 0.0, 1.0))
        return np.concatenate((qpos[..., :2], _yaw(quat)[..., None]), axis=-1), tilt


@functools.lru_cache(maxsize=16)
def _scene(options: PhysicsOptions) -> _Scene:
    model = build_model("stage", options)
    rod_x = model.jnt_qposadr[model.joint("rod_x").id]
    rod = slice(int(rod_x), int(rod_x) + 2)
    data = mujoco.MjData(model)
    if options.box_joints == "planar":
        data.qpos[model.jnt_qposadr[model.joint("box_yaw").id]] = BOX_START[2]
    mujoco.mj_step(model, data, nstep=_steps(0.5, options.timestep, "box settling"))  # rod at the origin
    qpos0 = np.zeros(model.nq)
    if options.box_joints == "planar":
        qpos0[2], qpos0[3] = data.qpos[2], BOX_START[2]  # keep only the settled height
    else:
        qpos0[:7] = [BOX_START[0], BOX_START[1], data.qpos[2], *_yaw_quaternion(BOX_START[2])]
    return _Scene(model, qpos0, rod, options.box_joints)


def _yaw_quaternion(yaw: float) -> list[float]:
    return [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]


@dataclass(frozen=True)
class _Schedule:
    """Controls and sampling of one episode layout, shared by all paths with ``T`` knots.

    The servo targets are evaluated in Hermite form, from the knot values ``y`` and slopes ``m`` of the
    interval a control interval falls in, with fixed weights and elementwise arithmetic. A product with a
    dense ``[U, T]`` weight matrix would be shorter, but BLAS sums in an order that depends on the matrix
    sizes, so the controls (and everything after them) would change in the last bits with the number of
    paths or the simulation segment: results would no longer be reproducible path by path.

    Attributes:
        interval: ``[U]`` knot interval ``k`` (between knots ``k`` and ``k + 1``) of each control interval
            of the push and the settling phase.
        position, velocity: ``[U, 4]`` weights of ``(y_k, m_k, y_k+1, m_k+1)`` giving the servo's position
            and velocity targets.
        slopes: ``[T, T]`` weights of the knot values giving the knot slopes (zero for linear paths).
        control_period: physics steps per control interval.
        sample_steps: ``[W]`` sorted physics-step counts at which the state is recorded (0: the start).
        knot_lower, knot_weight: ``[T]`` knot ``k`` lies between ``sample_steps[knot_lower[k]]`` and the
            next sample, at linear weight ``knot_weight[k]`` on the latter.
    """

    interval: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    slopes: np.ndarray
    control_period: int
    sample_steps: np.ndarray
    knot_lower: np.ndarray
    knot_weight: np.ndarray

    @property
    def num_steps(self) -> int:
        return self.interval.shape[0] * self.control_period


@functools.lru_cache(maxsize=32)
def _schedule(num_knots: int, settings: PushSettings) -> _Schedule:
    dt, hold = settings.options.timestep, settings.control_period
    push = _steps(settings.duration, settings.control_dt, "duration")
    settle = _steps(settings.settle, settings.control_dt, "settle")
    knot_times = np.linspace(0.0, settings.duration, num_knots)
    spacing = knot_times[1]
    midpoints = (np.arange(push) + 0.5) * settings.control_dt
    interval = np.minimum((midpoints / spacing).astype(int), num_knots - 2)
    tau = midpoints / spacing - interval
    if settings.interpolation == "cubic":
        slopes = CubicSpline(knot_times, np.eye(num_knots), axis=0)(knot_times, 1)
        position = np.stack(
            (
                2 * tau**3 - 3 * tau**2 + 1,
                (tau**3 - 2 * tau**2 + tau) * spacing,
                3 * tau**2 - 2 * tau**3,
                (tau**3 - tau**2) * spacing,
            ),
            axis=1,
        )
        velocity = np.stack(
            (
                (6 * tau**2 - 6 * tau) / spacing,
                3 * tau**2 - 4 * tau + 1,
                (6 * tau - 6 * tau**2) / spacing,
                3 * tau**2 - 2 * tau,
            ),
            axis=1,
        )
    else:
        slopes = np.zeros((num_knots, num_knots))
        zero = np.zeros_like(tau)
        position = np.stack((1 - tau, zero, tau, zero), axis=1)
        velocity = np.stack((zero - 1 / spacing, zero, zero + 1 / spacing, zero), axis=1)
    # settling: hold the last knot (y_k+1 of the last interval) with zero velocity
    interval = np.concatenate((interval, np.full(settle, num_knots - 2)))
    position = np.concatenate((position, np.tile([0.0, 0.0, 1.0, 0.0], (settle, 1))))
    velocity = np.concatenate((velocity, np.zeros((settle, 4))))
    # knots fall between physics steps in general (2.5 s / 49 is not a multiple of dt): record the two
    # steps around each knot and interpolate; the settling phase is sampled every ~50 ms only to unwrap
    # the yaw safely up to the final state
    fractional = knot_times / dt
    lower = np.floor(fractional + 1e-9).astype(int)
    weight = np.where(fractional - lower > 1e-9, fractional - lower, 0.0)
    total = (push + settle) * hold
    settle_samples = np.linspace(push * hold, total, max(2, round(settings.settle / 0.05) + 1)).round()
    steps = np.unique(
        np.concatenate((lower, np.minimum(lower + 1, total), settle_samples.astype(int), [total]))
    )
    knot_lower = np.searchsorted(steps, lower)
    return _Schedule(interval, position, velocity, slopes, hold, steps, knot_lower, weight)


@dataclass(frozen=True)
class _Plan:
    """Planned paths with their knot slopes, each ``[N, T, 2]``."""

    values: np.ndarray
    slopes: np.ndarray

    @classmethod
    def of(cls, paths: np.ndarray, schedule: _Schedule) -> _Plan:
        slopes = np.zeros_like(paths)
        for j in range(paths.shape[1]):  # a fixed order of sums, whatever N (see _Schedule)
            slopes += schedule.slopes[None, :, j, None] * paths[:, j, None, :]
        return cls(paths, slopes)

    def __len__(self) -> int:
        return self.values.shape[0]

    def __getitem__(self, index) -> _Plan:
        return _Plan(self.values[index], self.slopes[index])

    def controls(self, schedule: _Schedule, first: int, count: int) -> np.ndarray:
        """Servo controls ``[N, count, 4]`` (``x*, y*, vx*, vy*``) of physics steps ``first`` to
        ``first + count - 1``."""
        intervals = np.arange(first, first + count) // schedule.control_period
        k = schedule.interval[intervals]
        terms = (self.values[:, k], self.slopes[:, k], self.values[:, k + 1], self.slopes[:, k + 1])
        out = np.empty((len(self), count, 4))
        for columns, weights in ((slice(0, 2), schedule.position), (slice(2, 4), schedule.velocity)):
            w = weights[intervals]
            out[:, :, columns] = (
                w[None, :, 0, None] * terms[0]
                + w[None, :, 1, None] * terms[1]
                + w[None, :, 2, None] * terms[2]
                + w[None, :, 3, None] * terms[3]
            )
        return out


def _yaw(quaternions: np.ndarray) -> np.ndarray:
    """Yaw (rad, in ``(-pi, pi]``) of ``[..., 4]`` unit quaternions ``(w, x, y, z)``."""
    w, x, y, z = np.moveaxis(quaternions, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _check_paths(paths: np.ndarray) -> np.ndarray:
    """``paths`` as a contiguous float64 ``[N, T >= 2, 2]`` array; a ``ValueError`` if it is not one."""
    paths = np.ascontiguousarray(paths, dtype=np.float64)
    if paths.ndim != 3 or paths.shape[2] != 2 or paths.shape[1] < 2:
        raise ValueError(f"paths must have shape [N, T >= 2, 2], got {list(paths.shape)}")
    if not np.isfinite(paths).all():
        raise ValueError("paths contain NaN or infinite values")
    return paths


def _at_knots(schedule: _Schedule, values: np.ndarray) -> np.ndarray:
    """``values [N, W, D]`` at ``schedule.sample_steps`` interpolated to the knot times: ``[N, T, D]``."""
    lower, weight = schedule.knot_lower, schedule.knot_weight[None, :, None]
    upper = np.minimum(lower + 1, values.shape[1] - 1)
    return (1.0 - weight) * values[:, lower] + weight * values[:, upper]


def simulate(
    paths: np.ndarray,
    settings: PushSettings | None = None,
    *,
    nthread: int = 1,
    backend: str = "batch",
) -> PushResult:
    """Execute planned rod paths in the stage scene, one independent episode per path.

    Args:
        paths: ``[N, T, 2]`` planned rod positions (m, world frame) at the ``T`` knots.
        settings: physics and timing (``PushSettings()``, the converged defaults, when None).
        nthread: threads to simulate on (the episodes are spread over them).
        backend: ``"batch"`` (``mujoco.batch``), ``"rollout"`` (``mujoco.rollout``) or ``"threads"``.

    Returns:
        The final box poses, executed rod paths and box poses at the knots (``PushResult``).
    """
    settings = settings or PushSettings()
    paths = _check_paths(paths)
    if backend not in RUNNERS:
        raise ValueError(f"unknown backend {backend!r}; choose from {list(BACKENDS)}")
    if nthread < 1:
        raise ValueError("nthread must be at least 1")
    n, num_knots = paths.shape[:2]
    scene = _scene(settings.options)
    schedule = _schedule(num_knots, settings)
    start, adjusted = resolve_start(paths[:, 0])
    qpos0 = np.repeat(scene.qpos0[None], n, axis=0)
    qpos0[:, scene.rod] = start
    if n == 0:
        samples = np.empty((0, len(schedule.sample_steps), scene.model.nq))
    else:
        samples = RUNNERS[backend](scene.model, qpos0, schedule, _Plan.of(paths, schedule), nthread)

    box, tilt = scene.box_pose(samples)
    # the free box's yaw comes from quaternions: unwrap it over the samples (>= 20 per second, while the
    # box cannot turn by pi in 50 ms), measured from the start; the hinge of the planar box is continuous
    box[:, :, 2] = np.unwrap(box[:, :, 2], axis=1)
    box[:, :, 2] += BOX_START[2] - box[:, :1, 2]
    return PushResult(
        final_pose=box[:, -1].copy(),
        rod_path=_at_knots(schedule, samples[:, :, scene.rod]),
        box_path=_at_knots(schedule, box),
        start=start,
        start_adjusted=adjusted,
        final_tilt=tilt[:, -1].copy(),
    )


def with_options(settings: PushSettings, **options) -> PushSettings:
    """``settings`` with some ``PhysicsOptions`` fields replaced."""
    return replace(settings, options=replace(settings.options, **options))
