"""The 3D helicopter, to Table 1's scale, posed from joint angles.

Scene frame: z up, the table at z = 0, the travel axis through the origin. The arm points
along +x at lam = 0; elevation turns it about -y (positive e lifts the head), pitch turns the
head about the arm (+x), lifting the front rotor (+y side). Angles in rad, lengths in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser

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


@dataclass
class HelicopterModel:
    """Handles of one drawn helicopter (the live one, or a translucent ghost)."""

    travel: viser.FrameHandle
    elevation: viser.FrameHandle
    head: viser.FrameHandle
    rotors: tuple[viser.FrameHandle, viser.FrameHandle]
    base: viser.SceneNodeHandle | None = None

    def pose(self, p: float, e: float, lam: float) -> None:
        self.travel.wxyz = quat((0, 0, 1), lam)
        self.elevation.wxyz = quat((0, -1, 0), e)
        self.head.wxyz = quat((1, 0, 0), p)

    def turn_rotors(self, angles: tuple[float, float]) -> None:
        """Set the propellers' angles [rad] (visual only)."""
        for i, a in enumerate(angles):
            self.rotors[i].wxyz = quat((0, 0, 1), a)

    def remove(self) -> None:
        for node in (self.travel, self.base):
            if node is not None:
                node.remove()


def spun(angles: tuple[float, float], vf: float, vb: float, dt: float) -> tuple[float, float]:
    """Propeller angles [rad] after ``dt`` [s], turning at a rate proportional to their volts."""
    return ((angles[0] + 6.0 * vf * dt) % (2 * math.pi), (angles[1] + 6.0 * vb * dt) % (2 * math.pi))


def pivot_height(prm: HeliParams) -> float:
    """Elevation axis height: the head rests on the table at e = -e_off."""
    return prm.l_h * math.sin(prm.e_off) + 0.06


def add_helicopter(scene: viser.SceneApi, name: str, prm: HeliParams, opacity: float | None = None,
                   tint: tuple[int, int, int] | None = None) -> HelicopterModel:
    """Base, travel column, arm with counterweight, head with two rotors; returns the handles."""
    h = pivot_height(prm)
    col = (lambda c: tint or c)  # noqa: E731
    kw = {"opacity": opacity, "cast_shadow": opacity is None}
    base = None
    if opacity is None:
        base = scene.add_cylinder(f"{name}/base", radius=0.16, height=0.04, color=DARK, position=(0, 0, 0.02))
    travel = scene.add_frame(f"{name}/travel", show_axes=False)
    scene.add_cylinder(f"{name}/travel/column", radius=0.025, height=h, color=col(STEEL),
                       position=(0, 0, h / 2), **kw)
    elev = scene.add_frame(f"{name}/travel/elev", show_axes=False, position=(0, 0, h))
    length = prm.l_h + prm.l_c
    scene.add_box(f"{name}/travel/elev/arm", color=col(STEEL), dimensions=(length, 0.025, 0.025),
                  position=((prm.l_h - prm.l_c) / 2, 0, 0), **kw)
    scene.add_cylinder(f"{name}/travel/elev/counterweight", radius=0.05, height=0.12, color=col(DARK),
                       position=(-prm.l_c, 0, 0), wxyz=quat((0, 1, 0), math.pi / 2), **kw)
    head = scene.add_frame(f"{name}/travel/elev/head", show_axes=False, position=(prm.l_h, 0, 0))
    scene.add_box(f"{name}/travel/elev/head/bar", color=col(DARK), dimensions=(0.05, 2 * prm.l_p, 0.03), **kw)
    rotors = []
    for label, y, color in (("front", prm.l_p, ORANGE), ("back", -prm.l_p, BLUE)):
        scene.add_cylinder(f"{name}/travel/elev/head/{label}_motor", radius=0.025, height=0.07,
                           color=col(DARK), position=(0, y, 0.035), **kw)
        hub = scene.add_frame(f"{name}/travel/elev/head/{label}_rotor", show_axes=False, position=(0, y, 0.075))
        scene.add_box(f"{name}/travel/elev/head/{label}_rotor/blade", color=col(color),
                      dimensions=(0.203, 0.022, 0.004), **kw)
        rotors.append(hub)
    return HelicopterModel(travel, elev, head, (rotors[0], rotors[1]), base)


def add_table(scene: viser.SceneApi) -> viser.SceneNodeHandle:
    table = scene.add_box("/table", color=(190, 170, 140), dimensions=(2.4, 2.4, 0.02), position=(0, 0, -0.01),
                          cast_shadow=False)
    scene.add_grid("/table/grid", width=2.4, height=2.4, cell_size=0.1, position=(0, 0, 0.001))
    return table


CAMERA_PRESETS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "Front": ((2.2, 0.0, 0.9), (0.3, 0.0, 0.35)),
    "Side": ((0.3, -2.3, 0.8), (0.3, 0.0, 0.35)),
    "Top": ((0.01, 0.0, 3.0), (0.0, 0.0, 0.0)),
    "Three-quarter": ((1.7, -1.7, 1.2), (0.2, 0.0, 0.3)),
}
