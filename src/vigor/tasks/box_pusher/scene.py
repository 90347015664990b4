"""The Box Pusher scene as an ``mujoco.MjSpec``: a table, a heavy box and a vertical push rod.

Frame (shared by every mode): the origin is the Panda's base at table height, ``x`` points away from the
robot, ``y`` to its left, ``z`` up; the table top is the plane ``z = 0``. The box starts centred at
``BOX_START = (0.5, 0.0)``, half a metre in front of the base, with yaw 0 (its faces along ``x`` and ``y``).

Modes:

* ``stage`` (built here): the rod hangs from a compliant planar x-y stage, two slide joints whose
  ``qpos`` are the rod's world ``x, y``, each driven by a PD position servo. It stands in for the Panda
  holding the rod with a fixed height and a downward orientation (paper C.3): the servo is stiff enough to
  track the planned path in free space but yields when the rod pushes the 2 kg box, so the executed path
  deviates from the planned one during contact as in the paper's Figure 10.
* ``panda`` (:func:`panda_spec`): the same table and box (``add_table``, ``add_box``,
  ``set_physics_options``) added to the arm's spec from the Panda Reacher's ``panda.xml``, with the rod
  mounted on the arm's ``hand`` body, pointing down along the hand's approach axis, its lowest point
  ``PANDA_ROD_EXTENSION`` beyond the grasp target (site ``rod_tip``). The arm's joint servos are driven by
  inverse kinematics (``panda_execution.simulate_panda``) so that the tip follows the planned x-y path at
  ``ROD_CLEARANCE`` above the table with the hand pointing straight down.

Physical parameters follow fancy_gym's box-pushing scene (box mass 2.0 kg, friction 0.3, elliptic cones,
impratio 3, Newton solver); the box there is a 10 x 10 x 2 cm plate with thin walls, here a 10 cm cube.

The box's joints (``PhysicsOptions.box_joints``):

* ``planar`` (default): slides along x, y and z and a hinge about z; the box cannot tilt. It rests on the
  table through its four bottom corners (MuJoCo's box-plane contact), which in this mode always carry equal
  loads, and its vertical slide is damped (``BOX_Z_DAMPING``).
* ``free``: a free joint, as in fancy_gym. It is kept for comparison only: MuJoCo's convex contact model
  gives a sliding contact a separation velocity of the order of friction x slip speed, so a sliding box
  hops off the table every few steps (tens of um, at 0.1 m/s and 2 ms). A free box lands on different
  corners each time and rocks, and the final pose of an off-centre push becomes chaotic: a 0.1 um change
  of the planned path moved it by 0.7 mm, a 1 um change by 1.5 mm and 0.009 rad, and the 0.25 ms and
  0.5 ms simulations of one push disagree by 4.3 mm and 0.032 rad, so no timestep converges. Without tilt
  the hop lifts all four corners alike and the in-plane motion converges (benchmarks/box_pusher_physics.py
  measures both). What the planar box gives up is tipping (impossible here anyway: pushed at most 10 cm
  high with friction 0.3, a 10 cm cube tips only above 17 cm) and the shift of load onto the leading
  edge, which makes a free box turn more (about -0.36 rad instead of -0.13 rad for a 15 cm push 1.5 cm
  off-centre).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from vigor.tasks.panda_reacher.kinematics import panda_mjcf_path

# ---------------------------------------------------------------------------------------------- box
BOX_HALF_SIZE = np.array([0.05, 0.05, 0.05])  # m; a 10 cm cube
BOX_MASS = 2.0  # kg
#: Sliding, torsional, rolling friction of the box (fancy_gym's values). The box geom has priority 1, so
#: its coefficients are used for both of its contacts (box-table and rod-box) whatever the others say.
BOX_FRICTION = np.array([0.3, 0.001, 0.0001])
#: Start pose ``(x, y, yaw)`` of the box centre on the table.
BOX_START = np.array([0.5, 0.0, 0.0])

# ---------------------------------------------------------------------------------------------- rod
ROD_RADIUS = 0.01  # m
#: Height of the rod's lowest point above the table: the rod never touches the table, only the box's side.
ROD_CLEARANCE = 0.01  # m
ROD_LENGTH = 0.2  # m, tip to top; taller than the box so only the rod's side meets it
#: Mass moved by the stage servos (rod plus carriage), kg. With the gains below the servo is critically
#: damped (kv = 2 sqrt(kp m)), natural frequency 20 rad/s.
ROD_MASS = 1.0
#: Stage servo gains per axis. The force is ``kp (x* - x) + kv (v* - v)`` with the planned position ``x*``
#: and velocity ``v*`` (a position and a velocity actuator per joint), so free-space motion has no
#: steady lag; pushing the box (sliding friction 0.3 * 2 kg * g = 5.9 N) makes the rod trail the plan
#: by about 5.9 / 400 = 1.5 cm, the visible but moderate deviation of Figure 10.
STAGE_KP = 400.0  # N/m
STAGE_KV = 40.0  # N s/m
#: Actuator order of the stage mode: the controls are ``[x*, y*, vx*, vy*]``.
STAGE_ACTUATORS = ("rod_x", "rod_y", "rod_vx", "rod_vy")

TABLE_FRICTION = np.array([0.3, 0.001, 0.0001])
BOX_JOINTS = ("planar", "free")
#: Damping of the planar box's vertical slide, N s/m (time constant m / c = 7 ms): it calms the contact
#: model's hop (module docstring) and acts on nothing in the plane. On the 73 pushes of the convergence
#: check, 2 ms against 0.5 ms: 0 N s/m gives up to 5.6 mm / 0.024 rad (3 pushes over 2 mm or 0.02 rad),
#: 100 up to 3.4 mm (3 over), 300 up to 1.4 mm / 0.018 rad (none over), 1000 up to 3.0 mm (5 over).
BOX_Z_DAMPING = 300.0

# Collision bits: the table meets the box only (bit 0), the rod meets the box only (bit 1). The rod is
# 1 cm above the table, so excluding rod-table pairs changes nothing but saves the collision tests.
_TABLE_BITS = 1
_ROD_BITS = 2
_BOX_BITS = _TABLE_BITS | _ROD_BITS


@dataclass(frozen=True)
class PhysicsOptions:
    """MuJoCo ``<option>`` values of the scene.

    The defaults are the settings chosen by the convergence check (``benchmarks/box_pusher_physics.py``;
    physics.py's module docstring has the table): against a 0.5 ms reference, a 2 ms Newton step with
    elliptic cones and the Euler integrator keeps all 73 check pushes within 2 mm and 0.02 rad of their
    final box pose (worst 1.36 mm, 0.018 rad), at about 54 episodes/s per core (3 s episodes); 4 ms
    misses on 5 of the 73 (up to 4.1 mm), pyramidal cones by ~10 cm.

    Attributes:
        timestep: physics step, s.
        solver: ``"newton"`` or ``"cg"``.
        cone: friction cone, ``"elliptic"`` or ``"pyramidal"``.
        impratio: ratio of frictional to normal constraint impedance (3 as in fancy_gym: less slip).
        tolerance: solver tolerance (fancy_gym's 1e-10; Newton reaches it in a few iterations).
        iterations: maximum solver iterations.
        integrator: ``"euler"`` or ``"implicitfast"``.
        box_joints: ``"planar"`` or ``"free"`` (module docstring).
    """

    timestep: float = 0.002
    solver: str = "newton"
    cone: str = "elliptic"
    impratio: float = 3.0
    tolerance: float = 1e-10
    iterations: int = 100
    integrator: str = "euler"
    box_joints: str = "planar"


_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


def _choice(table: dict, value: str, what: str):
    if value not in table:
        raise ValueError(f"unknown {what} {value!r}; choose from {sorted(table)}")
    return table[value]


def set_physics_options(spec: mujoco.MjSpec, options: PhysicsOptions) -> None:
    """Write ``options`` into ``spec.option`` (gravity stays MuJoCo's default, -9.81 m/s^2 along z)."""
    spec.option.timestep = options.timestep
    spec.option.solver = _choice(_SOLVERS, options.solver, "solver")
    spec.option.cone = _choice(_CONES, options.cone, "cone")
    spec.option.integrator = _choice(_INTEGRATORS, options.integrator, "integrator")
    spec.option.impratio = options.impratio
    spec.option.tolerance = options.tolerance
    spec.option.iterations = options.iterations


def add_table(spec: mujoco.MjSpec) -> mujoco.MjsGeom:
    """Add the table top, an infinite plane at ``z = 0`` (drawn 1.5 m x 1.5 m around the box)."""
    return spec.worldbody.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[BOX_START[0], BOX_START[1], 0.0],
        size=[0.75, 0.75, 0.05],
        friction=TABLE_FRICTION,
        contype=_TABLE_BITS,
        conaffinity=_TABLE_BITS,
        rgba=[0.8, 0.75, 0.65, 1.0],
    )


def add_box(spec: mujoco.MjSpec, start: np.ndarray = BOX_START, joints: str = "planar") -> mujoco.MjsBody:
    """Add the box, body ``box``, resting on the table at ``start`` ``(x, y, yaw)``.

    ``joints="planar"``: slides ``box_x``, ``box_y``, ``box_z`` (world axes, displacements from the start
    centre) and hinge ``box_yaw`` (the yaw itself: the body is not rotated, start the hinge at ``start[2]``).
    ``joints="free"``: free joint ``box``, ``qpos`` = centre ``x, y, z`` and quaternion ``w, x, y, z``.
    """
    _choice({name: name for name in BOX_JOINTS}, joints, "box joints")
    half_yaw = 0.5 * float(start[2]) if joints == "free" else 0.0
    body = spec.worldbody.add_body(
        name="box",
        pos=[float(start[0]), float(start[1]), float(BOX_HALF_SIZE[2])],
        quat=[np.cos(half_yaw), 0.0, 0.0, np.sin(half_yaw)],
    )
    if joints == "free":
        body.add_freejoint(name="box")
    else:
        slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
        for name, kind, axis in (
            ("box_x", slide, [1, 0, 0]),
            ("box_y", slide, [0, 1, 0]),
            ("box_z", slide, [0, 0, 1]),
            ("box_yaw", hinge, [0, 0, 1]),
        ):
            joint = body.add_joint(name=name, type=kind, axis=axis)
            if name == "box_z":
                joint.damping = [BOX_Z_DAMPING, 0.0, 0.0]
    body.add_geom(
        name="box",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=BOX_HALF_SIZE,
        mass=BOX_MASS,
        friction=BOX_FRICTION,
        priority=1,
        contype=_BOX_BITS,
        conaffinity=_BOX_BITS,
        rgba=[0.8, 0.2, 0.2, 1.0],
    )
    return body


def add_rod_geom(
    body: mujoco.MjsBody, tip: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0), mass: float = ROD_MASS
) -> mujoco.MjsGeom:
    """Add the rod to ``body``: a capsule (analytic capsule-box contacts) whose lowest point is ``tip`` in
    the body's frame and whose axis points from there along ``up`` (body frame; world up for the stage,
    the hand's ``-z`` for the Panda). Shared by the stage and the Panda's hand."""
    tip = np.asarray(tip, dtype=float)
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    bottom = tip + ROD_RADIUS * up
    top = tip + (ROD_LENGTH - ROD_RADIUS) * up
    return body.add_geom(
        name="rod",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=np.concatenate((bottom, top)),
        size=[ROD_RADIUS, 0.0, 0.0],
        mass=mass,
        contype=_ROD_BITS,
        conaffinity=_ROD_BITS,
        rgba=[0.3, 0.3, 0.35, 1.0],
    )


def add_stage_rod(spec: mujoco.MjSpec) -> mujoco.MjsBody:
    """Add the rod on its x-y stage: body ``rod`` with slide joints ``rod_x``, ``rod_y`` (``qpos`` = the
    rod's world x, y, since the body sits at the origin) and the actuators of ``STAGE_ACTUATORS``."""
    body = spec.worldbody.add_body(name="rod", pos=[0.0, 0.0, 0.0])
    for axis, name in ((0, "rod_x"), (1, "rod_y")):
        direction = [0.0, 0.0, 0.0]
        direction[axis] = 1.0
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=direction)
    add_rod_geom(body, tip=[0.0, 0.0, ROD_CLEARANCE])
    # position servos first, then the velocity terms, so that the controls are STAGE_ACTUATORS' order
    for name in ("rod_x", "rod_y"):
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=STAGE_KP, kv=0.0)
    for name in ("rod_x", "rod_y"):
        actuator = spec.add_actuator(
            name=name.replace("rod_", "rod_v"), target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        actuator.set_to_velocity(kv=STAGE_KV)
    return body


def stage_spec(options: PhysicsOptions | None = None) -> mujoco.MjSpec:
    """The ``stage`` scene: table, box at ``BOX_START`` and the rod on its stage."""
    spec = mujoco.MjSpec()
    spec.modelname = "box_pusher_stage"
    options = options or PhysicsOptions()
    set_physics_options(spec, options)
    add_table(spec)
    add_box(spec, joints=options.box_joints)
    add_stage_rod(spec)
    return spec


#: Distance of the rod's lowest point beyond the Panda's grasp target along the hand's approach axis, m:
#: with the tip ROD_CLEARANCE above the table the grasp target is 16 cm up and the hand clears the 10 cm
#: box by 6 cm.
PANDA_ROD_EXTENSION = 0.15
#: The rod on the Panda is light (an aluminium tube): the wrist's servos carry it.
PANDA_ROD_MASS = 0.1
#: Joint angles (joints 1-7, rad) the inverse kinematics starts from: the Panda's "ready" posture, the hand
#: pointing straight down in front of the robot.
PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def panda_spec(options: PhysicsOptions | None = None) -> mujoco.MjSpec:
    """The ``panda`` scene: the Panda Reacher's ``panda.xml`` with table, box and the rod on body ``hand``
    (site ``rod_tip`` at its lowest point)."""
    spec = mujoco.MjSpec.from_file(str(panda_mjcf_path()))
    spec.modelname = "box_pusher_panda"
    options = options or PhysicsOptions()
    set_physics_options(spec, options)
    add_table(spec)
    add_box(spec, joints=options.box_joints)
    hand = spec.body("hand")
    tip = np.array([0.0, 0.0, 0.105 + PANDA_ROD_EXTENSION])  # the grasp target is 0.105 along the hand's z
    add_rod_geom(hand, tip=tip, up=(0.0, 0.0, -1.0), mass=PANDA_ROD_MASS)
    hand.add_site(name="rod_tip", pos=tip)
    return spec


def build_model(mode: str = "stage", options: PhysicsOptions | None = None) -> mujoco.MjModel:
    """Compile the scene of ``mode`` (``stage`` or ``panda``)."""
    if mode == "stage":
        return stage_spec(options).compile()
    if mode == "panda":
        return panda_spec(options).compile()
    raise ValueError(f"unknown Box Pusher scene mode {mode!r}; choose from ['panda', 'stage']")
