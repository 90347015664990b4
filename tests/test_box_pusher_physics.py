"""The Box Pusher's physics layer: the stage scene and ``simulate`` on hand-made rod paths."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from vigor.tasks.box_pusher.convergence import convergence_errors, reference_pushes
from vigor.tasks.box_pusher.physics import (
    BACKENDS,
    START_CLEARANCE,
    PushSettings,
    resolve_start,
    simulate,
    with_options,
)
from vigor.tasks.box_pusher.scene import (
    BOX_HALF_SIZE,
    BOX_MASS,
    BOX_START,
    ROD_CLEARANCE,
    ROD_RADIUS,
    STAGE_ACTUATORS,
    PhysicsOptions,
    build_model,
)

PUSHES = reference_pushes()
REACH = ROD_RADIUS + START_CLEARANCE  # rod centre to box face once a start is moved out


def test_scene_parameters() -> None:
    model = build_model()
    box, rod = model.geom("box"), model.geom("rod")
    assert model.body("box").mass[0] == pytest.approx(BOX_MASS)
    np.testing.assert_allclose(box.size, BOX_HALF_SIZE)
    assert box.friction[0] == pytest.approx(0.3) and box.priority[0] == 1  # the box's friction rules
    assert model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and model.opt.impratio == pytest.approx(3.0)
    assert model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert [model.actuator(i).name for i in range(model.nu)] == list(STAGE_ACTUATORS)
    # the capsule's lowest point: its axis starts one radius above the tip
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lowest = data.geom_xpos[rod.id][2] - model.geom_size[rod.id][1] - ROD_RADIUS
    assert lowest == pytest.approx(ROD_CLEARANCE)
    assert build_model(options=PhysicsOptions(box_joints="free")).nq == 9
    assert build_model("panda").nu == 7  # the arm's joint servos drive the rod
    with pytest.raises(ValueError, match="solver"):
        build_model(options=PhysicsOptions(solver="pgs"))


def test_no_contact_leaves_the_box_and_tracks_the_plan() -> None:
    s = np.linspace(0.0, 1.0, 50)[:, None] ** 2 * (3 - 2 * np.linspace(0.0, 1.0, 50)[:, None])
    path = (np.array([0.2, -0.2]) + s * [0.05, 0.4])[None]  # rest to rest, 25 cm from the box at the closest
    result = simulate(path)
    np.testing.assert_allclose(result.final_pose[0], BOX_START, atol=1e-9)
    np.testing.assert_allclose(result.box_path[0], np.tile(BOX_START, (50, 1)), atol=1e-9)
    assert not result.start_adjusted[0]
    # free-space tracking: with position and velocity targets only the rod's inertia makes it lag
    assert np.abs(result.rod_path - path).max() < 1e-3


def test_straight_push_translates_without_rotation() -> None:
    """Through the centre along +x: the push is mirror-symmetric about the x axis, so any rotation or
    drift is round-off (amplified a little: pushing through the centre is an unstable equilibrium)."""
    result = simulate(PUSHES["straight"][None])
    x, y, yaw = result.final_pose[0]
    assert abs(yaw) < 1e-3 and abs(y) < 5e-4
    # the rod travels 30 cm, the first 4 cm to reach the box; at the end the servo still trails its target
    # by up to friction / kp = 1.5 cm, where static friction holds the box
    travel, gap = 0.30, 0.04
    assert travel - gap - 0.02 < x - BOX_START[0] < travel - gap


def test_executed_path_yields_during_contact() -> None:
    """Figure 10: the executed path follows the plan until the rod meets the box, then trails it."""
    plan = PUSHES["straight"]
    result = simulate(plan[None])
    deviation = np.linalg.norm(result.rod_path[0] - plan, axis=1)
    touching = result.box_path[0, :, 0] > BOX_START[0] + 1e-4
    first = int(np.argmax(touching))
    assert deviation[: first - 1].max() < 2e-3
    assert deviation[touching].max() > 5e-3


def test_off_centre_pushes_rotate_both_ways() -> None:
    """A push left (+y) of the centre along +x turns the box clockwise (negative yaw), one to the right
    anticlockwise; the two are mirror images."""
    result = simulate(np.stack((PUSHES["left"], PUSHES["right"])))
    left, right = result.final_pose
    assert left[2] < -0.1 and right[2] > 0.1
    np.testing.assert_allclose(left * [1, -1, -1], right, atol=1e-3)


def test_resolve_start() -> None:
    x0, y0 = BOX_START[:2]
    a = BOX_HALF_SIZE[0]
    points = np.array(
        [
            [x0, y0],  # the centre: leaves through the -x face (towards the robot)
            [x0 + 0.01, y0 + 0.04],  # inside, nearest the +y face
            [x0 + a + 0.005, y0],  # outside the +x face but closer than the rod radius
            [x0 + a + 0.005, y0 + a + 0.005],  # diagonal to a corner, 7 mm away
            [x0 - a - 0.05, y0],  # well clear
        ]
    )
    start, adjusted = resolve_start(points)
    np.testing.assert_array_equal(adjusted, [True, True, True, True, False])
    np.testing.assert_allclose(start[0], [x0 - a - REACH, y0])
    np.testing.assert_allclose(start[1], [x0 + 0.01, y0 + a + REACH])
    np.testing.assert_allclose(start[2], [x0 + a + REACH, y0])
    np.testing.assert_allclose(start[3], [x0 + a + REACH / np.sqrt(2), y0 + a + REACH / np.sqrt(2)])
    np.testing.assert_array_equal(start[4], points[4])
    # a rotated box: the centre leaves through its own -x face
    turned, _ = resolve_start(np.array([[x0, y0]]), np.array([x0, y0, np.pi / 2]))
    np.testing.assert_allclose(turned[0], [x0, y0 - a - REACH], atol=1e-12)


def test_start_inside_the_box_shoves_it_away() -> None:
    """The rod starts outside the box and the servo, commanded into the box, pushes it along +x."""
    hold = np.tile([BOX_START[0] - BOX_HALF_SIZE[0] + 0.03, BOX_START[1]], (1, 50, 1))
    result = simulate(hold)
    assert result.start_adjusted[0]
    np.testing.assert_allclose(result.start[0], [BOX_START[0] - BOX_HALF_SIZE[0] - REACH, BOX_START[1]])
    np.testing.assert_allclose(result.rod_path[0, 0], result.start[0])
    # pushed until the servo's force (kp x penetration of the target) drops to the box's friction
    x, y, yaw = result.final_pose[0]
    assert 0.01 < x - BOX_START[0] < 0.05 and abs(y) < 1e-4 and abs(yaw) < 1e-3


def test_batched_equals_one_at_a_time_and_backends_agree() -> None:
    paths = np.stack((PUSHES["left"], PUSHES["curve"], PUSHES["inside"]))
    batched = simulate(paths, nthread=2)
    for i, path in enumerate(paths):
        single = simulate(path[None], nthread=1)
        np.testing.assert_array_equal(single.final_pose[0], batched.final_pose[i])
        np.testing.assert_array_equal(single.rod_path[0], batched.rod_path[i])
        np.testing.assert_array_equal(single.box_path[0], batched.box_path[i])
    for backend in BACKENDS:
        other = simulate(paths, nthread=2, backend=backend)
        np.testing.assert_array_equal(other.final_pose, batched.final_pose)
        np.testing.assert_array_equal(other.rod_path, batched.rod_path)
    assert simulate(np.zeros((0, 50, 2))).final_pose.shape == (0, 3)


def test_result_shapes_and_knot_sampling() -> None:
    result = simulate(PUSHES["curve"][None].repeat(2, axis=0))
    assert result.final_pose.shape == (2, 3) and result.rod_path.shape == (2, 50, 2)
    assert result.box_path.shape == (2, 50, 3) and result.final_tilt.shape == (2,)
    np.testing.assert_allclose(result.box_path[:, 0], np.tile(BOX_START, (2, 1)), atol=1e-12)
    # the last knot is 2.5 s, the final pose 0.5 s later: the box has (nearly) stopped in between
    assert np.abs(result.final_pose[:, :2] - result.box_path[:, -1, :2]).max() < 0.01


def test_linear_interpolation_and_control_hold_run() -> None:
    settings = PushSettings(interpolation="linear", control_period=5)
    result = simulate(PUSHES["straight"][None], settings)
    assert 0.22 < result.final_pose[0, 0] - BOX_START[0] < 0.26


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError, match="shape"):
        simulate(np.zeros((2, 50, 3)))
    with pytest.raises(ValueError, match="NaN"):
        simulate(np.full((1, 50, 2), np.nan))
    with pytest.raises(ValueError, match="backend"):
        simulate(np.zeros((1, 50, 2)), backend="gpu")
    with pytest.raises(ValueError, match="multiple"):
        PushSettings(duration=2.5003)
    with pytest.raises(ValueError, match="interpolation"):
        PushSettings(interpolation="quintic")


def test_reduced_convergence_check() -> None:
    """The default settings against the 0.5 ms reference on two rotating pushes (the full check is
    benchmarks/box_pusher_physics.py)."""
    pushes = {name: PUSHES[name] for name in ("left", "curve")}
    errors = convergence_errors(PushSettings(), pushes=pushes)
    assert errors.within_tolerance, (errors.position, errors.angle)
    # and the known-bad coarse step is caught
    coarse = convergence_errors(with_options(PushSettings(), timestep=0.01), pushes=pushes)
    assert not coarse.within_tolerance


def test_free_box_mode_runs() -> None:
    """The free-jointed box (kept for comparison) reports the same kind of pose, from its quaternion."""
    settings = PushSettings(options=PhysicsOptions(box_joints="free"))
    result = simulate(np.stack((PUSHES["straight"], PUSHES["right"])), settings)
    straight, right = result.final_pose
    assert 0.22 < straight[0] - BOX_START[0] < 0.26 and abs(straight[2]) < 1e-3
    assert right[2] > 0.1  # turns anticlockwise, as the planar box does
    assert result.final_tilt.max() < 0.01
