"""The convergence study of the Box Pusher's physics settings: how far a candidate ``PushSettings`` moves
the final box poses away from those of a finer-step reference.

Candidates and the reference (``REFERENCE_SETTINGS``) simulate the same planned pushes: the named
``reference_pushes`` (straight, off-centre, curved, sliding off a corner, starting inside the box, ...)
and seeded ``random_pushes`` in every direction. A candidate passes when every push's final box pose is
within ``POSITION_TOLERANCE`` and ``ANGLE_TOLERANCE`` of the reference's. Off-centre pushes are sensitive:
a tiny change of the plan moves their final pose visibly, at the reference step as well, so the
tolerances sit at the level of the reference's own noise and the random pushes, not the named ones, are
what separate close candidates. ``benchmarks/box_pusher_physics.py`` runs the full comparison and picks
the default settings; the tests run a reduced one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vigor.tasks.box_pusher.physics import PushSettings, simulate
from vigor.tasks.box_pusher.scene import BOX_HALF_SIZE, BOX_START, ROD_RADIUS, PhysicsOptions

#: The reference of the convergence check: a 0.5 ms step with MuJoCo's default (Euler) integrator, the
#: solver and cone of fancy_gym (Newton, elliptic, tolerance 1e-10), controls every step.
REFERENCE_SETTINGS = PushSettings(options=PhysicsOptions(timestep=0.0005, integrator="euler"))
POSITION_TOLERANCE = 0.002  # m
ANGLE_TOLERANCE = 0.02  # rad


def _minimum_jerk(start: np.ndarray, end: np.ndarray, num_knots: int) -> np.ndarray:
    """``[T, 2]`` straight path from ``start`` to ``end`` with a minimum-jerk (smooth, rest-to-rest)
    timing, the shape of a calm hand-guided push."""
    s = np.linspace(0.0, 1.0, num_knots)[:, None]
    return start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (np.asarray(end) - start)


def reference_pushes(num_knots: int = 50) -> dict[str, np.ndarray]:
    """The convergence check's planned paths ``[T, 2]`` by name; each starts 4 cm clear of the box.

    * ``straight``: along +x through the box centre, 30 cm (translation only);
    * ``left`` / ``right``: the same 3 cm to the left (+y) / right (-y) of the centre: the box turns
      clockwise / anticlockwise while it is pushed;
    * ``long``: along +y from the box's -y side through its centre, 45 cm, faster (peak 0.34 m/s);
    * ``curve``: a quadratic Bezier curve that starts along +x and bends to the left;
    * ``towards``: along -x from the far side towards the robot, 2 cm to the left, 25 cm;
    * ``corner``: along +x 4 cm to the left, 30 cm: the rod slides off the box's corner;
    * ``nudge``: along +x through the centre, 8 cm: the box moves about 3 cm, then static friction holds it;
    * ``inside``: starts 3 cm inside the box's -x face, 1 cm to the left, then 20 cm along +x: the rod
      starts moved out of the box (``resolve_start``) and the servo shoves the box away at once.
    """
    x0, y0 = BOX_START[:2]
    clear = BOX_HALF_SIZE[0] + ROD_RADIUS + 0.04
    behind, beyond, side = x0 - clear, x0 + clear, y0 - BOX_HALF_SIZE[1] - ROD_RADIUS - 0.04

    def along_x(start: float, length: float, offset: float) -> np.ndarray:
        return _minimum_jerk(np.array([start, y0 + offset]), [start + length, y0 + offset], num_knots)

    pushes = {
        "straight": along_x(behind, 0.30, 0.0),
        "left": along_x(behind, 0.30, 0.03),
        "right": along_x(behind, 0.30, -0.03),
        "long": _minimum_jerk(np.array([x0, side]), [x0, y0 + 0.35], num_knots),
    }
    s = _minimum_jerk(np.zeros(1), np.ones(1), num_knots)
    control = np.array([[behind, y0], [x0 + 0.15, y0], [x0 + 0.22, y0 + 0.15]])
    pushes["curve"] = (1 - s) ** 2 * control[0] + 2 * s * (1 - s) * control[1] + s**2 * control[2]
    pushes["towards"] = along_x(beyond, -0.25, 0.02)
    pushes["corner"] = along_x(behind, 0.30, 0.04)
    pushes["nudge"] = along_x(behind, 0.08, 0.0)
    pushes["inside"] = along_x(x0 - BOX_HALF_SIZE[0] + 0.03, 0.20, 0.01)
    return pushes


@dataclass
class ConvergenceErrors:
    """Final-pose errors of candidate settings against the reference, per reference push.

    Attributes:
        names: the pushes; position: ``[P]`` box-centre distance (m); angle: ``[P]`` |yaw difference|
            (rad); reference, candidate: ``[P, 3]`` final poses.
    """

    names: list[str]
    position: np.ndarray
    angle: np.ndarray
    reference: np.ndarray
    candidate: np.ndarray

    @property
    def within_tolerance(self) -> bool:
        return bool((self.position <= POSITION_TOLERANCE).all() and (self.angle <= ANGLE_TOLERANCE).all())


def random_pushes(count: int, seed: int = 0, num_knots: int = 50) -> dict[str, np.ndarray]:
    """``count`` seeded random straight pushes ``[T, 2]`` (names ``random-00``, ...), the validation set
    of the convergence check: a direction uniform on the circle, a lateral offset of the push line from
    the box centre uniform in +-4.5 cm (up to the corner), a start 2-5 cm behind a 6 cm circle around the
    centre (near the corners inside the box, then moved out by ``resolve_start``), 10-35 cm long."""
    rng = np.random.default_rng(seed)
    pushes = {}
    for i in range(count):
        angle = rng.uniform(0.0, 2.0 * np.pi)
        direction = np.array([math.cos(angle), math.sin(angle)])
        normal = np.array([-direction[1], direction[0]])
        offset, gap, length = rng.uniform(-0.045, 0.045), rng.uniform(0.02, 0.05), rng.uniform(0.10, 0.35)
        start = BOX_START[:2] - (0.06 + gap) * direction + offset * normal
        pushes[f"random-{i:02d}"] = _minimum_jerk(start, start + length * direction, num_knots)
    return pushes


def convergence_errors(
    candidate: PushSettings,
    reference: PushSettings = REFERENCE_SETTINGS,
    pushes: dict[str, np.ndarray] | None = None,
    nthread: int = 1,
    reference_poses: np.ndarray | None = None,
) -> ConvergenceErrors:
    """Simulate ``pushes`` (name -> ``[T, 2]``; by default ``reference_pushes()``) under both settings and
    compare the final poses; ``reference_poses [P, 3]`` skips the reference simulation when known."""
    pushes = reference_pushes() if pushes is None else pushes
    paths = np.stack(list(pushes.values()))
    if reference_poses is None:
        reference_poses = simulate(paths, reference, nthread=nthread).final_pose
    poses = simulate(paths, candidate, nthread=nthread).final_pose
    return ConvergenceErrors(
        names=list(pushes),
        position=np.linalg.norm(poses[:, :2] - reference_poses[:, :2], axis=1),
        angle=np.abs(poses[:, 2] - reference_poses[:, 2]),
        reference=reference_poses,
        candidate=poses,
    )
