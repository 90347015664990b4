"""Panda forward kinematics: against the spec's chain, the MuJoCo model, autograd, and the fast path."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from vigor.tasks.panda_reacher.kinematics import (
    JOINT7_LIMIT,
    JOINT_LIMITS,
    LINK_POINT_NAMES,
    NUM_LINK_POINTS,
    START_POSITION,
    grasp_target,
    grasp_target_jacobian,
    grasp_target_joint_major,
    link_origins,
    panda_mjcf_path,
)

ORIGINAL_PANDA = (
    Path(__file__).resolve().parents[2] / "shared/datasets/vigor-human-demos/panda_reacher/promp_fits"
)
#: MuJoCo body whose origin is each link point (the grasp target is a site).
LINK_BODIES = ("link3", "link4", "link5", "link7", "hand")


def _random_configurations(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1], size=(count, 6))


def _spec_chain(q: np.ndarray) -> np.ndarray:
    """The original code's transform chain literally, with generic 4x4 matrices: ``[6]`` -> grasp target."""

    def trans(x, y, z):
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        return m

    def rot_x(a):
        m = np.eye(4)
        m[1:3, 1:3] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        return m

    def rot_z(a):
        m = np.eye(4)
        m[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        return m

    table = [
        ((0, 0, 0.333), 0),
        ((0, 0, 0), -math.pi / 2),
        ((0, -0.316, 0), math.pi / 2),
        ((0.0825, 0, 0), math.pi / 2),
        ((-0.0825, 0.384, 0), -math.pi / 2),
        ((0, 0, 0), math.pi / 2),
        ((0.088, 0, 0), math.pi / 2),
    ]
    transform = np.eye(4)
    for (xyz, roll), angle in zip(table, [*q, 0.0], strict=True):
        transform = transform @ trans(*xyz) @ rot_x(roll) @ rot_z(angle)
    transform = transform @ trans(0, 0, 0.107) @ rot_z(-math.pi / 4) @ trans(0, 0, 0.105)
    return transform[:3, 3]


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(panda_mjcf_path()))


def _mujoco_points(model: mujoco.MjModel, configurations: np.ndarray) -> np.ndarray:
    """``[n, 6, 3]``: MuJoCo's positions of the link points (bodies, then the grasptarget site)."""
    data = mujoco.MjData(model)
    site = model.site("grasptarget").id
    bodies = [model.body(name).id for name in LINK_BODIES]
    out = np.zeros((len(configurations), NUM_LINK_POINTS, 3))
    for i, q in enumerate(configurations):
        data.qpos[:6] = q
        data.qpos[6] = 0.0
        mujoco.mj_kinematics(model, data)
        out[i, :5] = data.xpos[bodies]
        out[i, 5] = data.site_xpos[site]
    return out


# ------------------------------------------------------------------------------------------ constants
def test_constants():
    assert JOINT_LIMITS.shape == (6, 2)
    assert (JOINT_LIMITS[:, 0] < START_POSITION).all() and (START_POSITION < JOINT_LIMITS[:, 1]).all()
    np.testing.assert_allclose(JOINT_LIMITS[3], [-3.1416, 0.0873])
    np.testing.assert_allclose(JOINT_LIMITS[5], [-0.0873, 3.8223])
    assert len(LINK_POINT_NAMES) == NUM_LINK_POINTS == 6
    assert panda_mjcf_path().is_file()


# -------------------------------------------------------------------------------------- correctness
def test_grasp_target_matches_the_spec_chain():
    configurations = _random_configurations(100)
    expected = np.array([_spec_chain(q) for q in configurations])
    np.testing.assert_allclose(grasp_target(configurations).numpy(), expected, rtol=0, atol=1e-12)


def test_grasp_target_matches_mujoco(model):
    configurations = _random_configurations(200, seed=1)
    expected = _mujoco_points(model, configurations)[:, -1]
    np.testing.assert_allclose(grasp_target(configurations).numpy(), expected, rtol=0, atol=1e-9)


def test_link_origins_match_mujoco(model):
    configurations = _random_configurations(200, seed=2)
    points = link_origins(configurations)
    assert points.shape == (200, NUM_LINK_POINTS, 3)
    np.testing.assert_allclose(points.numpy(), _mujoco_points(model, configurations), rtol=0, atol=1e-9)
    # the last point is the grasp target; joint 6's origin (left out) is joint 5's
    torch.testing.assert_close(points[:, -1], grasp_target(configurations), rtol=0, atol=1e-12)


def test_link_points_all_move():
    """Every link point depends on the joint angles (the fixed shoulder points are left out)."""
    points = link_origins(_random_configurations(50, seed=3)).numpy()
    assert (points.std(axis=0) > 0.01).all()


def test_start_position_is_in_front_of_the_robot(model):
    start = grasp_target(START_POSITION).numpy()
    np.testing.assert_allclose(start, _mujoco_points(model, START_POSITION[None])[0, -1], atol=1e-12)
    # about (0.573, -0.002, 0.185): half a metre in front of the base, low
    assert 0.5 < start[0] < 0.65 and abs(start[1]) < 0.01 and 0.1 < start[2] < 0.3


def test_joint7_does_not_move_the_grasp_target(model):
    data = mujoco.MjData(model)
    site = model.site("grasptarget").id
    positions = []
    for angle in (-2.0, 0.0, 1.5):
        data.qpos[:6] = START_POSITION
        data.qpos[6] = angle
        mujoco.mj_kinematics(model, data)
        positions.append(data.site_xpos[site].copy())
    np.testing.assert_allclose(positions[0], positions[1], atol=1e-12)
    np.testing.assert_allclose(positions[2], positions[1], atol=1e-12)


@pytest.mark.skipif(not ORIGINAL_PANDA.is_dir(), reason=f"original Panda data not shipped ({ORIGINAL_PANDA})")
def test_matches_the_original_data():
    joints = np.load(ORIGINAL_PANDA / "joint.npz")["arr_0"]
    cartesian = np.load(ORIGINAL_PANDA / "cartesian.npz")["arr_0"]
    np.testing.assert_allclose(grasp_target(joints).numpy(), cartesian, rtol=0, atol=1e-10)


# -------------------------------------------------------------------------------------- dtypes, paths
def test_dtypes_and_batch_shapes():
    configurations = _random_configurations(12, seed=4)
    assert grasp_target(configurations).dtype == torch.float64
    assert grasp_target(configurations.tolist()).dtype == torch.float64
    single = torch.tensor(configurations, dtype=torch.float32)
    assert grasp_target(single).dtype == torch.float32
    batched = torch.as_tensor(configurations).reshape(3, 4, 6)
    assert grasp_target(batched).shape == (3, 4, 3)
    assert link_origins(batched).shape == (3, 4, NUM_LINK_POINTS, 3)
    assert grasp_target_jacobian(batched).shape == (3, 4, 3, 6)
    assert grasp_target(configurations[0]).shape == (3,)


def test_joint_major_fast_path_matches():
    configurations = torch.as_tensor(_random_configurations(3000, seed=5))
    expected = grasp_target(configurations)  # [N, 3]
    joint_major = configurations.T.contiguous().reshape(6, 30, 100)
    fast = grasp_target_joint_major(joint_major)
    assert fast.shape == (3, 30, 100) and fast.dtype == torch.float64
    torch.testing.assert_close(fast.reshape(3, -1).T, expected, rtol=0, atol=1e-13)
    fast32 = grasp_target_joint_major(joint_major.float())
    assert fast32.dtype == torch.float32
    torch.testing.assert_close(fast32.double().reshape(3, -1).T, expected, rtol=0, atol=1e-5)
    # non-contiguous input and an output buffer
    out = torch.empty(3, 3000, dtype=torch.float64)
    result = grasp_target_joint_major(configurations.T, out=out)
    assert result is out
    torch.testing.assert_close(out.T, expected, rtol=0, atol=1e-13)
    x, y, z = grasp_target_joint_major(configurations.T.contiguous())  # unpacks like a tuple
    torch.testing.assert_close(z, expected[:, 2], rtol=0, atol=1e-13)


def test_joint_major_rejects_wrong_layout():
    with pytest.raises(ValueError, match="joint-major"):
        grasp_target_joint_major(torch.zeros(10, 6))


# ---------------------------------------------------------------------------------------- Jacobian
def test_jacobian_matches_autograd():
    configurations = torch.as_tensor(_random_configurations(64, seed=6)).requires_grad_(True)
    autograd = torch.autograd.functional.jacobian(lambda q: grasp_target(q).sum(0), configurations)
    analytic = grasp_target_jacobian(configurations.detach())
    torch.testing.assert_close(analytic, autograd.permute(1, 0, 2), rtol=0, atol=1e-12)


def test_jacobian_matches_finite_differences():
    configurations = _random_configurations(16, seed=7)
    step = 1e-6
    numeric = np.stack(
        [
            (
                grasp_target(configurations + step * np.eye(6)[j]).numpy()
                - grasp_target(configurations - step * np.eye(6)[j]).numpy()
            )
            / (2 * step)
            for j in range(6)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(grasp_target_jacobian(configurations).numpy(), numeric, rtol=0, atol=1e-8)


# ------------------------------------------------------------------------------------------- MJCF
def test_mjcf_structure(model):
    joints = [model.joint(f"joint{i}") for i in range(1, 8)]
    np.testing.assert_allclose(np.array([j.range for j in joints[:6]]), JOINT_LIMITS)
    np.testing.assert_allclose(joints[6].range, [-JOINT7_LIMIT, JOINT7_LIMIT])
    assert model.nq == model.nv == model.nu == 7
    for i in range(1, 8):
        actuator = model.actuator(f"actuator{i}")
        assert actuator.trnid[0] == model.joint(f"joint{i}").id
        assert actuator.gainprm[0] > 100  # a position servo: gain kp, bias -kp q - kv qdot
        assert actuator.biasprm[1] == -actuator.gainprm[0] and actuator.biasprm[2] < 0
    for name in ("link0", "hand"):
        model.body(name)
    assert not (model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE).any()  # the including scene adds a floor
    assert not (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH).any()
    np.testing.assert_array_equal(model.body("link0").pos, 0.0)
    assert 15 < model.body_mass.sum() < 25  # the Panda arm weighs about 18 kg


def test_mjcf_can_be_extended_into_a_scene():
    """A scene adds a floor and a tool on ``hand`` through ``MjSpec`` and compiles."""
    spec = mujoco.MjSpec.from_file(str(panda_mjcf_path()))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1])
    rod = spec.body("hand").add_body(name="rod", pos=[0, 0, 0.1])
    rod.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.01, 0.1, 0], mass=0.1)
    model = spec.compile()
    assert model.nbody == 11  # world, link0..link7, hand, rod
    assert model.body("rod").parentid[0] == model.body("hand").id


def test_position_servos_hold_the_start_posture(model):
    """With the default timestep (0.002 s, Euler) the servos hold the start posture and track a step."""
    data = mujoco.MjData(model)
    data.qpos[:6] = START_POSITION
    data.ctrl[:6] = START_POSITION
    for _ in range(250):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[:6], START_POSITION, atol=1e-3)
    data.ctrl[:6] = START_POSITION + 0.1
    for _ in range(500):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos[:6], START_POSITION + 0.1, atol=2e-3)
    assert np.abs(data.qvel).max() < 1e-2  # settled, no chatter
