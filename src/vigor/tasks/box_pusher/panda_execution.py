"""Executing planned rod paths with the Panda arm (the ``panda`` scene of ``scene.py``): the ``simulate``
of the Box Pusher's ``panda`` mode.

The rod tip follows the same interpolated plan as the stage's servo (``physics._schedule`` and
``physics._Plan``), at height ``ROD_CLEARANCE``, starting where ``physics.resolve_start`` puts the rod.
An episode runs in steps:

1. ``_tip_targets``: the plan's positions every ``PANDA_IK_PERIOD`` physics steps as rod tip targets;
2. ``panda_joint_targets``: inverse kinematics (damped least squares on MuJoCo's site Jacobian of
   ``rod_tip``, position and a fixed downward orientation, a null-space pull to the ready posture) turns
   them into joint targets, each solution warm-started from the previous one;
3. ``_servo_controls``: the joint targets interpolated linearly to every physics step, plus the velocity
   feed-forward that cancels the position servos' damping lag in free space;
4. ``_run_episode``: the arm starts at rest at the start point's solution and the controls are stepped,
   recording the state and the rod tip at the schedule's sample steps.

``simulate_panda`` runs the episodes on a thread pool and interpolates the samples to the knots, as the
stage simulator does.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np

from vigor.tasks.box_pusher.physics import (
    PushResult,
    PushSettings,
    _at_knots,
    _check_paths,
    _Plan,
    _Schedule,
    _schedule,
    _steps,
    resolve_start,
)
from vigor.tasks.box_pusher.scene import BOX_START, PANDA_READY, ROD_CLEARANCE, PhysicsOptions, build_model

#: Damping (lambda^2, m^2) of the damped-least-squares inverse kinematics on the rod tip's 6-D Jacobian.
PANDA_IK_DAMPING = 1e-4
#: Gain of the pull towards the ready posture in the Jacobian's null space (the arm has 7 joints for the
#: 6 constraints of position plus a fixed downward orientation).
PANDA_NULLSPACE_GAIN = 0.05
#: Physics steps between two inverse-kinematics solutions; the joint targets are interpolated linearly in
#: between (the plan moves only a few millimetres in that time).
PANDA_IK_PERIOD = 5


@dataclass(frozen=True)
class _PandaScene:
    """The compiled ``panda`` model, its start state (box at rest, arm at the ready posture), the rod tip
    site, the downward target orientation and the servos' damping-to-stiffness ratios."""

    model: mujoco.MjModel
    qpos0: np.ndarray
    site: int
    orientation: np.ndarray  # [4] target quaternion of the hand (z straight down)
    lead: np.ndarray  # [7] kv / kp of the joint servos: the velocity feed-forward of ctrl

    def box_pose(self, qpos: np.ndarray) -> np.ndarray:
        return qpos[..., [7, 8, 10]] + [BOX_START[0], BOX_START[1], 0.0]


@functools.lru_cache(maxsize=4)
def _panda_scene(options: PhysicsOptions) -> _PandaScene:
    if options.box_joints != "planar":
        raise ValueError("the panda mode supports the planar box only")
    model = build_model("panda", options)
    data = mujoco.MjData(model)
    data.qpos[:7] = PANDA_READY
    data.ctrl[:] = PANDA_READY
    mujoco.mj_forward(model, data)
    site = model.site("rod_tip").id
    # the hand's orientation at the ready posture with its approach axis made exactly vertical
    x_axis = data.site_xmat[site].reshape(3, 3)[:, 0].copy()
    x_axis[2] = 0.0
    x_axis /= np.linalg.norm(x_axis)
    z_axis = np.array([0.0, 0.0, -1.0])
    rotation = np.stack((x_axis, np.cross(z_axis, x_axis), z_axis), axis=1)
    orientation = np.empty(4)
    mujoco.mju_mat2Quat(orientation, rotation.ravel())
    mujoco.mj_step(model, data, nstep=_steps(0.5, options.timestep, "box settling"))
    qpos0 = np.zeros(model.nq)
    qpos0[:7] = PANDA_READY
    qpos0[9] = data.qpos[9]  # the box's settled height
    lead = -model.actuator_biasprm[:7, 2] / model.actuator_gainprm[:7, 0]
    return _PandaScene(model, qpos0, site, orientation, lead)


def _ik_step(
    scene: _PandaScene, data: mujoco.MjData, q: np.ndarray, target: np.ndarray, buffers: tuple
) -> np.ndarray:
    """One damped-least-squares step of joints ``q [7]`` towards the rod tip at ``target [3]`` with the
    downward orientation; returns the new joints (clipped to the joint ranges)."""
    model, site = scene.model, scene.site
    jacp, jacr, quat, error = buffers
    data.qpos[:7] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_jacSite(model, data, jacp, jacr, site)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site])
    error[:3] = target - data.site_xpos[site]
    mujoco.mju_subQuat(error[3:], scene.orientation, quat)
    error[3:] = data.site_xmat[site].reshape(3, 3) @ error[3:]  # subQuat's rotation is in the site frame
    jac = np.concatenate((jacp[:, :7], jacr[:, :7]))
    gram = jac @ jac.T + PANDA_IK_DAMPING * np.eye(6)
    step = jac.T @ np.linalg.solve(gram, error)
    pull = PANDA_NULLSPACE_GAIN * (PANDA_READY - q)
    step += pull - jac.T @ np.linalg.solve(gram, jac @ pull)
    return np.clip(q + step, model.jnt_range[:7, 0], model.jnt_range[:7, 1])


def panda_joint_targets(
    scene: _PandaScene, tips: np.ndarray, start_iterations: int = 100, iterations: int = 2
) -> np.ndarray:
    """Joint targets ``[U, 7]`` that put the rod tip at ``tips [U, 3]`` with the hand pointing down:
    ``start_iterations`` steps from the ready posture for the first point, then ``iterations`` steps per
    point warm-started from the previous solution."""
    data = mujoco.MjData(scene.model)
    buffers = (np.zeros((3, scene.model.nv)), np.zeros((3, scene.model.nv)), np.zeros(4), np.zeros(6))
    q = PANDA_READY.copy()
    out = np.empty((len(tips), 7))
    for u, tip in enumerate(tips):
        for _ in range(start_iterations if u == 0 else iterations):
            q = _ik_step(scene, data, q, tip, buffers)
        out[u] = q
    return out


def _ik_grid(num_steps: int) -> np.ndarray:
    """Physics steps ``[G]`` at which the inverse kinematics is solved: every ``PANDA_IK_PERIOD`` steps,
    the last one repeated at the end so that the grid covers the whole episode."""
    grid = np.arange(0, num_steps + PANDA_IK_PERIOD, PANDA_IK_PERIOD)
    return np.minimum(grid, num_steps - 1)


def _tip_targets(plan: _Plan, schedule: _Schedule, grid: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Rod tip targets ``[G, 3]`` of one planned path (``plan`` of length 1) at the physics steps ``grid``:
    the interpolated plan at height ``ROD_CLEARANCE``, the first one moved to the resolved ``start [2]``."""
    controls = plan.controls(schedule, 0, schedule.num_steps)[0]  # [steps, 4]
    tips = np.concatenate((controls[grid, :2], np.full((len(grid), 1), ROD_CLEARANCE)), axis=1)
    tips[0, :2] = start
    return tips


def _servo_controls(
    scene: _PandaScene, joints: np.ndarray, grid: np.ndarray, num_steps: int, timestep: float
) -> np.ndarray:
    """Joint servo controls ``[num_steps, 7]`` from the joint targets ``joints [G, 7]`` at the physics
    steps ``grid``: linearly interpolated to every step, plus ``(kv / kp) dq*/dt`` so that the servo's
    damping term does not make the arm lag the targets in free space."""
    position = np.stack([np.interp(np.arange(num_steps), grid, joints[:, j]) for j in range(7)], axis=1)
    velocity = np.gradient(position, timestep, axis=0)
    return position + scene.lead * velocity


def _run_episode(
    scene: _PandaScene, schedule: _Schedule, ctrl: np.ndarray, q_start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Step the arm from rest at joints ``q_start [7]`` under ``ctrl [steps, 7]``; returns ``qpos [W, nq]``
    and the rod tip position ``[W, 3]`` at ``schedule.sample_steps``."""
    model = scene.model
    data = mujoco.MjData(model)
    data.qpos[:] = scene.qpos0
    data.qpos[:7] = q_start
    samples = np.empty((len(schedule.sample_steps), model.nq))
    tip_samples = np.empty((len(schedule.sample_steps), 3))
    samples[0] = data.qpos
    mujoco.mj_forward(model, data)
    tip_samples[0] = data.site_xpos[scene.site]
    done = 0
    for j, target in enumerate(schedule.sample_steps[1:], start=1):
        while done < target:
            data.ctrl[:] = ctrl[done]
            mujoco.mj_step(model, data)
            done += 1
        samples[j] = data.qpos
        mujoco.mj_kinematics(model, data)
        tip_samples[j] = data.site_xpos[scene.site]
    return samples, tip_samples


def _panda_episode(
    scene: _PandaScene, schedule: _Schedule, plan: _Plan, start: np.ndarray, timestep: float
) -> tuple[np.ndarray, np.ndarray]:
    """One planned path (``plan`` of length 1, rod start ``start [2]``) executed by the arm: the
    ``_run_episode`` samples."""
    grid = _ik_grid(schedule.num_steps)
    joints = panda_joint_targets(scene, _tip_targets(plan, schedule, grid, start))
    ctrl = _servo_controls(scene, joints, grid, schedule.num_steps, timestep)
    return _run_episode(scene, schedule, ctrl, joints[0])


def simulate_panda(
    paths: np.ndarray, settings: PushSettings | None = None, *, nthread: int = 1
) -> PushResult:
    """Execute planned rod paths with the Panda: the ``simulate`` of the ``panda`` mode (see the module
    docstring for the steps). Only ``settings.options`` with the planar box are supported.

    Args:
        paths: ``[N, T, 2]`` planned rod positions (m, world frame).
        settings: physics and timing (``PushSettings()`` when None).
        nthread: threads the episodes are spread over.

    Returns:
        A :class:`~vigor.tasks.box_pusher.physics.PushResult`; ``rod_path`` is the simulated tip position
        at the knots.
    """
    settings = settings or PushSettings()
    paths = _check_paths(paths)
    scene = _panda_scene(settings.options)
    n, num_knots = paths.shape[:2]
    schedule = _schedule(num_knots, settings)
    start, adjusted = resolve_start(paths[:, 0])
    plan = _Plan.of(paths, schedule)
    timestep = settings.options.timestep

    def episode(i: int) -> tuple[np.ndarray, np.ndarray]:
        return _panda_episode(scene, schedule, plan[i : i + 1], start[i], timestep)

    with ThreadPoolExecutor(max_workers=nthread) as pool:
        results = list(pool.map(episode, range(n)))
    num_samples = len(schedule.sample_steps)
    samples = np.stack([r[0] for r in results]) if n else np.empty((0, num_samples, scene.model.nq))
    tips = np.stack([r[1] for r in results]) if n else np.empty((0, num_samples, 3))
    box = scene.box_pose(samples)
    return PushResult(
        final_pose=box[:, -1].copy(),
        rod_path=_at_knots(schedule, tips[..., :2]),
        box_path=_at_knots(schedule, box),
        start=start,
        start_adjusted=adjusted,
        final_tilt=np.zeros(n),
    )
