"""The rig in Foxglove's 3D panel: frame transforms from telemetry, and the rig's parts as a scene.

Frames are :mod:`plant.geometry`'s joints (``travel`` under ``world``, ``elevation`` under
``travel``, ``pitch`` under ``elevation``, each at its joint's offset and turned by its angle
about its axis) from the measured angles y = (p, e, λ); the same tree under ``estimate/`` from
the estimate x̂. The scene holds :mod:`plant.geometry`'s parts (base, column, arm,
counterweight, head, two motors with their rotors), each in the frame it moves with, and a
translucent orange copy of the moving parts in the estimate's frames (the console's ghost).

Messages are Foxglove's well-known ``foxglove.FrameTransforms`` and ``foxglove.SceneUpdate``,
protobuf-encoded by the Foxglove SDK, with the SDK's own schemas.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from foxglove.messages import (Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, Pose,
                               Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3)

from backend.bus.keys import RigKeys
from backend.bus.messages import MessageError
from backend.bus.schemas import ChannelSpec
from backend.bus.telemetry import TELEMETRY_SIZE, telemetry_time, unpack_telemetry
from plant.geometry import NO_TURN, WORLD, Part, joint_angles, rig_geometry
from plant.params import HeliParams
from plant.signals import E, LAM, P, Y_E, Y_LAM, Y_P

ESTIMATE = "estimate/"
TF_RATE_HZ = 30.0                             # transforms per second of loop time
SCENE_EVERY_S = 5.0                           # the scene again every 5 s (for readers that do not backfill)

STEEL = (120, 125, 135)
DARK = (45, 48, 55)
ORANGE = (235, 130, 40)
BLUE = (60, 120, 220)
GHOST = (235, 130, 40)
GHOST_ALPHA = 0.35

_TF_SCHEMA = FrameTransforms.get_schema()
_SCENE_SCHEMA = SceneUpdate.get_schema()
TF_SPEC = ChannelSpec(_TF_SCHEMA.name, _TF_SCHEMA.encoding, bytes(_TF_SCHEMA.data), "protobuf")
SCENE_SPEC = ChannelSpec(_SCENE_SCHEMA.name, _SCENE_SCHEMA.encoding, bytes(_SCENE_SCHEMA.data), "protobuf")


_F32 = struct.Struct("<f")
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def quat(axis: Vec3, angle: float) -> Quat:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about the unit vector ``axis``.

    Components are rounded to float32, the precision of the telemetry's angles: the float64
    fields then end in zero bits, which is most of what keeps the transforms small in a file.
    """
    s = _f32(math.sin(angle / 2))
    return (axis[0] * s, axis[1] * s, axis[2] * s, _f32(math.cos(angle / 2)))


def _f32(x: float) -> float:
    return _F32.unpack(_F32.pack(x))[0]


def _q(q: Quat) -> Quaternion:
    return Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _color(rgb: tuple[int, int, int], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=alpha)


def joint_poses(prm: HeliParams, p: float, e: float, lam: float,
                prefix: str = "") -> list[tuple[str, str, Vec3, Quat]]:
    """(parent, child, translation [m], rotation (x, y, z, w)) of travel, elevation and pitch.

    Angles p, e, λ [rad]; the child frame's origin and axes expressed in its parent's frame.
    """
    angles = joint_angles(p, e, lam)
    return [(j.parent if j.parent == WORLD else prefix + j.parent, prefix + j.name, j.offset,
             quat(j.axis, angles[j.name])) for j in rig_geometry(prm).joints]


def joint_transforms(prm: HeliParams, p: float, e: float, lam: float, ns: int,
                     prefix: str = "") -> list[FrameTransform]:
    """:func:`joint_poses` as ``foxglove.FrameTransform`` stamped ``ns`` [ns since the epoch]."""
    stamp = _stamp(ns)
    return [FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                           translation=Vector3(x=o[0], y=o[1], z=o[2]), rotation=_q(q))
            for parent, child, o, q in joint_poses(prm, p, e, lam, prefix)]


def telemetry_transforms(prm: HeliParams, data: bytes, ns: int) -> FrameTransforms:
    """Both trees (measured, and ``estimate/``) from one telemetry payload (:class:`MessageError` if bad)."""
    t = unpack_telemetry(data)
    angles = (t.y[Y_P], t.y[Y_E], t.y[Y_LAM]), (t.xhat[P], t.xhat[E], t.xhat[LAM])
    if not all(math.isfinite(a) for tree in angles for a in tree):
        raise MessageError("telemetry angles are not finite: no transform")
    return FrameTransforms(transforms=joint_transforms(prm, *angles[0], ns)
                           + joint_transforms(prm, *angles[1], ns, ESTIMATE))


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
          turn: tuple[Vec3, float] = NO_TURN) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_q(quat(*turn)))


# Foxglove's entities: id -> the parts of :mod:`plant.geometry` it draws (the head is the bar,
# each motor entity carries its rotor's blade first)
ENTITIES = {"column": ("column",), "arm": ("arm",), "counterweight": ("counterweight",), "head": ("bar",),
            "front_motor": ("front_rotor", "front_motor"), "back_motor": ("back_rotor", "back_motor")}
COLOURS = {"base": DARK, "column": STEEL, "arm": STEEL, "counterweight": DARK, "bar": DARK,
           "front_motor": DARK, "back_motor": DARK, "front_rotor": ORANGE, "back_rotor": BLUE}


def _primitive(part: Part, color: Color) -> CubePrimitive | CylinderPrimitive:
    """One part as a Foxglove primitive in its frame (cylinders' axes along +z)."""
    x, y, z = part.centre
    size = Vector3(x=part.size[0], y=part.size[1], z=part.size[2])
    kind = CubePrimitive if part.shape == "box" else CylinderPrimitive
    return kind(pose=_pose(x, y, z, part.turn), size=size, color=color)


def _parts(prm: HeliParams, prefix: str, tint: tuple[int, int, int] | None,
           alpha: float) -> dict[str, tuple[str, list[CubePrimitive], list[CylinderPrimitive]]]:
    """Entity id -> (frame, cubes, cylinders) of the moving parts."""
    parts = rig_geometry(prm).parts
    out: dict[str, tuple[str, list[CubePrimitive], list[CylinderPrimitive]]] = {}
    for entity, names in ENTITIES.items():
        prims = [_primitive(parts[n], _color(tint or COLOURS[n], alpha)) for n in names]
        out[entity] = (prefix + parts[names[0]].frame, [c for c in prims if isinstance(c, CubePrimitive)],
                       [c for c in prims if isinstance(c, CylinderPrimitive)])
    return out


def rig_scene(prm: HeliParams, ns: int) -> SceneUpdate:
    """The rig's parts (and the estimate's ghost) at ``ns`` [ns since the epoch]; they never expire."""
    stamp = _stamp(ns)
    base = rig_geometry(prm).parts["base"]
    entities = [SceneEntity(timestamp=stamp, frame_id=WORLD, id="base", frame_locked=True,
                            cylinders=[_primitive(base, _color(COLOURS["base"]))])]
    for prefix, tint, alpha in (("", None, 1.0), (ESTIMATE, GHOST, GHOST_ALPHA)):
        for name, (frame, cubes, cylinders) in _parts(prm, prefix, tint, alpha).items():
            entities.append(SceneEntity(timestamp=stamp, frame_id=frame, id=prefix + name, frame_locked=True,
                                        cubes=cubes, cylinders=cylinders))
    return SceneUpdate(entities=entities)


@dataclass
class RigChannels:
    """Turns a rig's telemetry into transforms (at :data:`TF_RATE_HZ` of loop time) and the scene.

    Call with each recorded (key, payload, log time [ns]); returns the derived messages as
    (topic, spec, payload, log time). Telemetry that does not decode derives nothing.
    """

    prm: HeliParams
    tf_topic: str
    scene_topic: str
    scene_due: bool = False          # set to send the scene with the next tick (a new live subscriber)
    _last_bin: int = -1
    _last_scene_ns: int | None = None

    def __call__(self, key: str, payload: bytes, ns: int) -> list[tuple[str, ChannelSpec, bytes, int]]:
        if not key.endswith("/telemetry"):
            return []
        t = telemetry_time(payload)          # the tick time alone: the full decode only when a slot opens
        if t is None or len(payload) != TELEMETRY_SIZE:
            return []
        out: list[tuple[str, ChannelSpec, bytes, int]] = []
        if self.scene_due or self._last_scene_ns is None or not 0 <= ns - self._last_scene_ns < SCENE_EVERY_S * 1e9:
            self.scene_due = False
            out.append((self.scene_topic, SCENE_SPEC, rig_scene(self.prm, ns).encode(), ns))
            self._last_scene_ns = ns
        tick_bin = math.floor(t * TF_RATE_HZ) if math.isfinite(t) else -1
        if tick_bin != self._last_bin:          # a new 1/TF_RATE_HZ slot of loop time (or a restart)
            self._last_bin = tick_bin
            try:
                out.append((self.tf_topic, TF_SPEC, telemetry_transforms(self.prm, payload, ns).encode(), ns))
            except MessageError:
                pass
        return out


def rig_channels(prm: HeliParams, rig: str) -> RigChannels:
    """The derivation for rig ``rig`` (its bus name): topics ``helilab/<rig>/tf`` and ``.../scene``."""
    k = RigKeys(rig)
    return RigChannels(prm, k.key("tf"), k.key("scene"))
