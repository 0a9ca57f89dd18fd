"""The rig's geometry: its joints, its parts and their sizes, and where the joint angles put them.

Every drawing of the rig (the console's 3D scene, Foxglove's 3D panel, the camera's test
picture) reads it. Lengths come from the rig file (Table 1: ``l_h``, ``l_c``, ``l_p``, and the
rest elevation ``e_off``); what the rig file does not give is one named constant below.

Frames: z up, the table at z = 0, the travel axis through the origin, the arm along +x at
λ = 0. Each joint's frame is its parent's, moved by a fixed offset and turned by its angle
about a fixed axis:

=============  =============  ===========  ====  =====
frame          parent         offset [m]   axis  angle
=============  =============  ===========  ====  =====
``travel``     ``world``      0            +z    λ
``elevation``  ``travel``     (0, 0, h)    −y    e
``pitch``      ``elevation``  (l_h, 0, 0)  +x    p
=============  =============  ===========  ====  =====

with the elevation axis at the height h that sets the head's pitch axis
:data:`HEAD_REST_HEIGHT` above the table when the arm rests (e = −e_off). Positive e lifts
the head, positive p lifts the front motor (the +y side), positive λ turns the head toward +y.
Angles in rad, lengths in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plant.params import HeliParams

Vec3 = tuple[float, float, float]
Turn = tuple[Vec3, float]          # (unit axis, angle [rad])

WORLD = "world"
FRAMES = (WORLD, "travel", "elevation", "pitch")
NO_TURN: Turn = ((1.0, 0.0, 0.0), 0.0)
ALONG_X: Turn = ((0.0, 1.0, 0.0), math.pi / 2)     # a cylinder's axis (+z) turned onto +x

HEAD_REST_HEIGHT = 0.06            # m, the pitch axis above the table with the arm resting
BASE_RADIUS, BASE_HEIGHT = 0.16, 0.04               # m, the foot on the table
COLUMN_RADIUS = 0.025              # m, the travel column
ARM_SECTION = 0.025                # m, the arm's square section
COUNTERWEIGHT_RADIUS, COUNTERWEIGHT_LENGTH = 0.05, 0.12
BAR_DEPTH, BAR_HEIGHT = 0.05, 0.03                  # m, the head's motor bar (its span is 2 l_p)
MOTOR_RADIUS, MOTOR_HEIGHT = 0.025, 0.07            # m, each motor, standing on the bar
ROTOR_HEIGHT = 0.075               # m, each rotor's hub above the bar's centre line
BLADE = (0.203, 0.022, 0.004)      # m, the propeller: span, chord, thickness
SKETCH_ROTOR_RADIUS = 0.1          # m, the rotor's disc in a flat sketch (the blade's half span, rounded)


@dataclass(frozen=True)
class Joint:
    """One joint: its frame ``name`` sits at ``offset`` [m] in ``parent``'s and turns about ``axis``."""

    name: str
    parent: str
    offset: Vec3
    axis: Vec3


@dataclass(frozen=True)
class Part:
    """One drawn part: a ``"box"`` or a ``"cylinder"`` centred at ``centre`` [m] in ``frame``.

    ``size`` is the extent along the part's own x, y, z [m] (a cylinder's axis is its z, its
    diameter ``size[0]``); ``turn`` takes the part's axes into the frame's.
    """

    frame: str
    shape: str
    size: Vec3
    centre: Vec3 = (0.0, 0.0, 0.0)
    turn: Turn = NO_TURN

    @property
    def radius(self) -> float:
        """A cylinder's radius [m]."""
        return self.size[0] / 2


@dataclass(frozen=True)
class RigGeometry:
    """The joints (travel, elevation, pitch, each the parent of the next) and the parts by name."""

    pivot_height: float
    joints: tuple[Joint, Joint, Joint]
    parts: dict[str, Part] = field(default_factory=dict)
    motor_y: dict[str, float] = field(default_factory=dict)   # "front", "back" -> y on the bar [m]


def pivot_height(prm: HeliParams) -> float:
    """Elevation axis height h [m]: the head rests :data:`HEAD_REST_HEIGHT` above the table at e = −e_off.

    .. math:: h = l_h \\sin e_{off} + h_{rest}
    """
    return prm.l_h * math.sin(prm.e_off) + HEAD_REST_HEIGHT


def rig_geometry(prm: HeliParams) -> RigGeometry:
    """The joints and parts of the rig ``prm``, sized from its lengths."""
    h, l_h, l_c, l_p = pivot_height(prm), prm.l_h, prm.l_c, prm.l_p
    joints = (Joint("travel", WORLD, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
              Joint("elevation", "travel", (0.0, 0.0, h), (0.0, -1.0, 0.0)),
              Joint("pitch", "elevation", (l_h, 0.0, 0.0), (1.0, 0.0, 0.0)))
    motor_y = {"front": l_p, "back": -l_p}
    parts = {
        "base": Part(WORLD, "cylinder", (2 * BASE_RADIUS, 2 * BASE_RADIUS, BASE_HEIGHT), (0.0, 0.0, BASE_HEIGHT / 2)),
        "column": Part("travel", "cylinder", (2 * COLUMN_RADIUS, 2 * COLUMN_RADIUS, h), (0.0, 0.0, h / 2)),
        "arm": Part("elevation", "box", (l_h + l_c, ARM_SECTION, ARM_SECTION), ((l_h - l_c) / 2, 0.0, 0.0)),
        "counterweight": Part("elevation", "cylinder",
                              (2 * COUNTERWEIGHT_RADIUS, 2 * COUNTERWEIGHT_RADIUS, COUNTERWEIGHT_LENGTH),
                              (-l_c, 0.0, 0.0), ALONG_X),
        "bar": Part("pitch", "box", (BAR_DEPTH, 2 * l_p, BAR_HEIGHT)),
    }
    for label, y in motor_y.items():
        parts[f"{label}_motor"] = Part("pitch", "cylinder", (2 * MOTOR_RADIUS, 2 * MOTOR_RADIUS, MOTOR_HEIGHT),
                                       (0.0, y, MOTOR_HEIGHT / 2))
        parts[f"{label}_rotor"] = Part("pitch", "box", BLADE, (0.0, y, ROTOR_HEIGHT))
    return RigGeometry(h, joints, parts, motor_y)


def rotation(axis: Vec3, angle: float) -> np.ndarray:
    """The 3 x 3 rotation by ``angle`` [rad] about the unit vector ``axis`` (Rodrigues).

    .. math:: R = \\cos\\theta\\,(I - a a^T) + a a^T + \\sin\\theta\\,[a]_\\times

    written so that a turn about a coordinate axis holds exactly 1, 0, cos θ and ±sin θ.
    """
    a = np.asarray(axis, dtype=float)
    x, y, z = a
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    outer = np.outer(a, a)
    return math.cos(angle) * (np.eye(3) - outer) + outer + math.sin(angle) * k


def joint_angles(p: float, e: float, lam: float) -> dict[str, float]:
    """Each joint's angle [rad] by frame name, from pitch p, elevation e and travel λ."""
    return {"travel": lam, "elevation": e, "pitch": p}


def frame_poses(geo: RigGeometry, p: float, e: float, lam: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World pose (rotation 3 x 3, origin (3,) [m]) of each frame for angles p, e, λ [rad].

    .. math::

        R_{travel} = R_z(\\lambda), \\quad
        R_{elevation} = R_z(\\lambda)\\,R_y(-e), \\quad
        R_{pitch} = R_z(\\lambda)\\,R_y(-e)\\,R_x(p)

        c = (0, 0, h)^T, \\qquad
        x_{head} = c + R_{elevation}\\,(l_h, 0, 0)^T
                 = (l_h \\cos e \\cos\\lambda,\\; l_h \\cos e \\sin\\lambda,\\; h + l_h \\sin e)^T
    """
    angles = joint_angles(p, e, lam)
    poses = {WORLD: (np.eye(3), np.zeros(3))}
    for j in geo.joints:
        r, t = poses[j.parent]
        poses[j.name] = (r @ rotation(j.axis, angles[j.name]), t + r @ np.asarray(j.offset))
    return poses


def part_centres(geo: RigGeometry, p: float, e: float, lam: float) -> dict[str, np.ndarray]:
    """World centre [m] of every part (shape (3,) each) for angles p, e, λ [rad]."""
    poses = frame_poses(geo, p, e, lam)
    return {name: poses[part.frame][1] + poses[part.frame][0] @ np.asarray(part.centre)
            for name, part in geo.parts.items()}


def rig_points(geo: RigGeometry, p: float, e: float, lam: float) -> dict[str, np.ndarray]:
    """World positions [m] of the rig's joints and ends for angles p, e, λ [rad] (shape (3,) each).

    ``foot`` (the travel axis on the table), ``pivot`` (the elevation axis), ``head`` (the
    pitch axis at the head), ``counterweight`` (its centre), ``front`` and ``back`` (where each
    motor's axis meets the bar), ``front_rotor`` and ``back_rotor`` (each rotor's hub):

    .. math::

        x_{cw} = c - R_{elevation}\\,(l_c, 0, 0)^T, \\qquad
        x_{front/back} = x_{head} \\pm R_{pitch}\\,(0, l_p, 0)^T, \\qquad
        x_{rotor} = x_{head} + R_{pitch}\\,(0, \\pm l_p, z_r)^T

    with z_r = :data:`ROTOR_HEIGHT`.
    """
    poses = frame_poses(geo, p, e, lam)
    (r_e, pivot), (r_p, head) = poses["elevation"], poses["pitch"]
    cw = geo.parts["counterweight"].centre
    points = {"foot": poses["travel"][1], "pivot": pivot, "head": head,
              "counterweight": pivot + r_e @ np.asarray(cw)}
    for label, y in geo.motor_y.items():
        points[label] = head + r_p @ np.array([0.0, y, 0.0])
        points[f"{label}_rotor"] = head + r_p @ np.asarray(geo.parts[f"{label}_rotor"].centre)
    return points
