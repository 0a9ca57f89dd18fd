"""The 3D helicopter, to Table 1's scale, posed from joint angles.

The joints, the parts and their sizes are :mod:`plant.geometry`'s (z up, the table at z = 0,
the travel axis through the origin, the arm along +x at λ = 0): each joint is a frame node,
each part a box or a cylinder in the frame it moves with. Angles in rad, lengths in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser

from plant.geometry import FRAMES, WORLD, Part, Vec3, joint_angles, rig_geometry
from plant.params import HeliParams

STEEL = (120, 125, 135)
DARK = (45, 48, 55)
ORANGE = (235, 130, 40)
BLUE = (60, 120, 220)


def quat(axis: tuple[float, float, float], angle: float) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a rotation by ``angle`` [rad] about ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    s = math.sin(angle / 2)
    return (math.cos(angle / 2), a[0] * s, a[1] * s, a[2] * s)


# the scene's node path of each frame of :mod:`plant.geometry`, under the model's name
FRAME_PATHS = {WORLD: "", "travel": "/travel", "elevation": "/travel/elev", "pitch": "/travel/elev/head"}
COLOURS = {"base": DARK, "column": STEEL, "arm": STEEL, "counterweight": DARK, "bar": DARK,
           "front_motor": DARK, "back_motor": DARK, "front_rotor": ORANGE, "back_rotor": BLUE}


@dataclass
class HelicopterModel:
    """Handles of one drawn helicopter (the live one, or a translucent ghost)."""

    travel: viser.FrameHandle
    elevation: viser.FrameHandle
    head: viser.FrameHandle
    rotors: tuple[viser.FrameHandle, viser.FrameHandle]
    axes: tuple[Vec3, Vec3, Vec3]            # the travel, elevation and pitch joints' axes
    base: viser.SceneNodeHandle | None = None

    @property
    def frame_names(self) -> tuple[str, ...]:
        """The scene names of the travel, elevation and pitch frames, then the rotors'."""
        return tuple(h.name for h in (self.travel, self.elevation, self.head, *self.rotors))

    def pose(self, p: float, e: float, lam: float) -> None:
        """Turn the travel, elevation and pitch frames to λ, e, p [rad] about their joints' axes."""
        for frame, wxyz in zip((self.travel, self.elevation, self.head), orientations(self.axes, p, e, lam)):
            frame.wxyz = wxyz

    def turn_rotors(self, angles: tuple[float, float]) -> None:
        """Set the propellers' angles [rad] (visual only)."""
        for rotor, wxyz in zip(self.rotors, rotor_orientations(angles)):
            rotor.wxyz = wxyz

    def remove(self) -> None:
        for node in (self.travel, self.base):
            if node is not None:
                node.remove()


def orientations(axes: tuple[Vec3, Vec3, Vec3], p: float, e: float, lam: float) -> tuple[tuple[float, ...], ...]:
    """The travel, elevation and pitch frames' quaternions (w, x, y, z) at p, e, λ [rad]
    (:meth:`HelicopterModel.pose` sets them; a frame computes them once for every browser's copy)."""
    angles = joint_angles(p, e, lam)
    return tuple(tuple(float(c) for c in quat(axis, angles[joint])) for axis, joint in zip(axes, FRAMES[1:]))


def rotor_orientations(angles: tuple[float, float]) -> tuple[tuple[float, ...], ...]:
    """The propellers' quaternions at their angles [rad] (:meth:`HelicopterModel.turn_rotors` sets them)."""
    return tuple(tuple(float(c) for c in quat((0, 0, 1), a)) for a in angles)


def spun(angles: tuple[float, float], vf: float, vb: float, dt: float) -> tuple[float, float]:
    """Propeller angles [rad] after ``dt`` [s], turning at a rate proportional to their volts."""
    return ((angles[0] + 6.0 * vf * dt) % (2 * math.pi), (angles[1] + 6.0 * vb * dt) % (2 * math.pi))


def _add_part(scene: viser.SceneApi, path: str, part: Part, color: tuple[int, int, int],
              position: Vec3 | None = None, **kw) -> viser.SceneNodeHandle:
    """One part of :mod:`plant.geometry` as a box or a cylinder at ``path``."""
    where = {"position": part.centre if position is None else position, "wxyz": quat(*part.turn)}
    if part.shape == "box":
        return scene.add_box(path, color=color, dimensions=part.size, **where, **kw)
    return scene.add_cylinder(path, radius=part.radius, height=part.size[2], color=color, **where, **kw)


def add_helicopter(scene: viser.SceneApi, name: str, prm: HeliParams, opacity: float | None = None,
                   tint: tuple[int, int, int] | None = None) -> HelicopterModel:
    """Base, travel column, arm with counterweight, head with two rotors; returns the handles."""
    geo = rig_geometry(prm)
    col = (lambda part: tint or COLOURS[part])  # noqa: E731
    kw = {"opacity": opacity, "cast_shadow": opacity is None}
    base = None
    if opacity is None:
        base = _add_part(scene, f"{name}/base", geo.parts["base"], DARK)
    frames: dict[str, viser.FrameHandle] = {}
    rotors = []
    for joint in geo.joints:
        path = f"{name}{FRAME_PATHS[joint.name]}"
        frames[joint.name] = scene.add_frame(path, show_axes=False, position=joint.offset)
        for label, part in geo.parts.items():
            if part.frame != joint.name:
                continue
            if label.endswith("_rotor"):        # the rotor turns in a frame of its own at its hub
                rotors.append(scene.add_frame(f"{path}/{label}", show_axes=False, position=part.centre))
                _add_part(scene, f"{path}/{label}/blade", part, col(label), position=(0.0, 0.0, 0.0), **kw)
            else:
                _add_part(scene, f"{path}/{label}", part, col(label), **kw)
    return HelicopterModel(frames["travel"], frames["elevation"], frames["pitch"], (rotors[0], rotors[1]),
                           (geo.joints[0].axis, geo.joints[1].axis, geo.joints[2].axis), base)


def add_table(scene: viser.SceneApi) -> viser.SceneNodeHandle:
    table = scene.add_box("/table", color=(190, 170, 140), dimensions=(2.4, 2.4, 0.02), position=(0, 0, -0.01),
                          cast_shadow=False)
    scene.add_grid("/table/grid", width=2.4, height=2.4, cell_size=0.1, position=(0, 0, 0.001))
    return table


DEFAULT_PRESET = "Three-quarter"      # the view every page opens with
# eye and target [m] of each preset; the default looks above the rig, so that the rig hovers in the
# view's lower half, under the video's window (which floats at the top, left of the control panel)
CAMERA_PRESETS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "Front": ((2.2, 0.0, 0.9), (0.3, 0.0, 0.35)),
    "Side": ((0.3, -2.3, 0.8), (0.3, 0.0, 0.35)),
    "Top": ((0.01, 0.0, 3.0), (0.0, 0.0, 0.0)),
    "Three-quarter": ((1.3, -1.25, 2.02), (0.2, 0.0, 1.0)),
}
# a phone's default: the rig at the top of the tall screen, above the sheet of controls (and its video)
PHONE_VIEW = ((1.65, -1.65, 0.51), (0.2, 0.0, -0.55))


def camera_view(name: str, phone: bool = False) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Eye and target [m] of the preset ``name`` (on a phone, its own view for the default)."""
    return PHONE_VIEW if phone and name == DEFAULT_PRESET else CAMERA_PRESETS[name]
