"""The rig's three drawings agree with its geometry: the console's 3D scene, Foxglove's 3D
panel and the camera's test picture each place the head, the rotors and the counterweight where
:mod:`plant.geometry` puts them, for the same angles.

Each is driven through its own code path: the console's scene is built and posed on a scene
that records its nodes (no browser); Foxglove's transforms and scene are decoded from the bytes
the server sends; the camera's picture is drawn with its drawing calls recorded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import ImageDraw

from app.console.scene import add_helicopter, orientations, rotor_orientations
from backend.bus.telemetry import pack_telemetry
from backend.camera import render
from backend.foxglove.rig import ESTIMATE, SCENE_SPEC, TF_SPEC, rig_channels
from plant.geometry import frame_poses, part_centres, rig_geometry, rig_points, rotation
from plant.params import HeliParams
from tests.protobuf_classes import message_class

RIGS = [HeliParams(), HeliParams(l_h=0.5, l_c=0.3, l_p=0.1, e_off=math.radians(20.0))]
# (p, e, λ) [rad], float32 values so that telemetry carries them exactly
ANGLES = [tuple(float(np.float32(a)) for a in t) for t in
          [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-0.5, 0.4, -2.5), (0.1, 0.45, 3.0), (-0.55, -0.5, -0.7),
           (0.0, math.radians(30.0), math.radians(90.0))]]
FLOAT32_QUAT = 1e-6     # m: Foxglove's quaternions are float32 on the wire (rounded there to keep files small)


def expected(prm: HeliParams, angles: tuple[float, float, float]) -> dict[str, np.ndarray]:
    """Where :mod:`plant.geometry` puts each part's centre and each joint, in world coordinates."""
    geo = rig_geometry(prm)
    return {**part_centres(geo, *angles), **rig_points(geo, *angles)}


# --- the console's scene ----------------------------------------------------------------------

class Node:
    def __init__(self, name: str = "", position=(0.0, 0.0, 0.0), wxyz=(1.0, 0.0, 0.0, 0.0), **_kw) -> None:
        self.name, self.position, self.wxyz = name, position, wxyz

    def remove(self) -> None:
        pass


class RecordingScene:
    """The three calls :func:`app.console.scene.add_helicopter` makes, each node kept by name."""

    def __init__(self) -> None:
        self.nodes: dict[str, Node] = {}

    def _add(self, name: str, *_args, **kw) -> Node:
        self.nodes[name] = Node(name, **kw)
        return self.nodes[name]

    add_frame = add_box = add_cylinder = add_grid = _add

    def world(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """A node's world pose (rotation, origin), composing every ancestor node by path."""
        r, t = np.eye(3), np.zeros(3)
        parts = name.split("/")
        for i in range(2, len(parts) + 1):
            node = self.nodes.get("/".join(parts[:i]))
            if node is not None:
                t = t + r @ np.asarray(node.position, dtype=float)
                r = r @ quat_matrix(node.wxyz[1:], node.wxyz[0])
        return r, t


class QueueingScene(RecordingScene):
    """A browser's scene as :class:`app.console.live_view.ClientScene` uses it: the scene messages it queues."""

    def __init__(self) -> None:
        super().__init__()
        self.queued: list = []

    def configure_environment_map(self, *_a, **_kw) -> None:
        pass

    configure_default_lights = configure_environment_map

    def _queue_scene_message(self, message) -> None:
        self.queued.append(message)


def quat_matrix(xyz, w) -> np.ndarray:
    x, y, z = xyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


VISER_NODES = {"base": "/rig/base", "column": "/rig/travel/column", "pivot": "/rig/travel/elev",
               "arm": "/rig/travel/elev/arm", "counterweight": "/rig/travel/elev/counterweight",
               "head": "/rig/travel/elev/head", "bar": "/rig/travel/elev/head/bar",
               "front_motor": "/rig/travel/elev/head/front_motor", "back_motor": "/rig/travel/elev/head/back_motor",
               "front_rotor": "/rig/travel/elev/head/front_rotor/blade",
               "back_rotor": "/rig/travel/elev/head/back_rotor/blade"}


@pytest.mark.parametrize("prm", RIGS, ids=["default", "small"])
@pytest.mark.parametrize("angles", ANGLES)
def test_the_consoles_scene_puts_the_parts_where_the_geometry_does(prm, angles):
    scene = RecordingScene()
    model = add_helicopter(scene, "/rig", prm)
    model.pose(*angles)
    want = expected(prm, angles)
    for name, path in VISER_NODES.items():
        np.testing.assert_allclose(scene.world(path)[1], want[name], rtol=0, atol=1e-9, err_msg=name)
    r_cw = scene.world(VISER_NODES["counterweight"])[0]
    r_arm = frame_poses(rig_geometry(prm), *angles)["elevation"][0]
    np.testing.assert_allclose(r_cw[:, 2], r_arm[:, 0], atol=1e-9)            # the counterweight lies along the arm


@pytest.mark.parametrize("prm", RIGS, ids=["default", "small"])
@pytest.mark.parametrize("angles", ANGLES)
def test_a_frames_orientations_computed_once_are_what_the_models_handles_set(prm, angles):
    scene = RecordingScene()
    model = add_helicopter(scene, "/rig", prm)
    model.pose(*angles)
    model.turn_rotors((0.4, 5.9))
    axes = tuple(j.axis for j in rig_geometry(prm).joints)
    want = orientations(axes, *angles) + rotor_orientations((0.4, 5.9))
    got = [scene.nodes[name].wxyz for name in model.frame_names]
    np.testing.assert_allclose(np.array(got, dtype=float), np.array(want), rtol=0, atol=1e-12)


def test_each_browser_is_sent_the_nodes_that_turned_under_the_handles_names():
    from app.console.live_view import ClientScene, Pose

    prm = HeliParams()
    axes = tuple(j.axis for j in rig_geometry(prm).joints)

    def pose(measured, estimate, reference, rotors=(0.0, 0.0)) -> Pose:
        turns = (orientations(axes, *measured) + rotor_orientations(rotors) + orientations(axes, *estimate)
                 + orientations(axes, *reference))
        return Pose(measured, estimate, reference, rotors, turns)

    scene = QueueingScene()
    client = type("Client", (), {"scene": scene})()
    view = ClientScene(client, prm)
    first = pose((0.1, -0.2, 0.5), (0.1, -0.2, 0.5), (0.0, 0.0, 0.5))
    view.apply(first)
    assert [(m.name, m.wxyz) for m in scene.queued] == list(zip(view.names, first.orientations))
    assert set(view.names) <= set(scene.nodes) and len(set(view.names)) == 11
    scene.queued.clear()
    view.apply(first)                                       # the same pose: nothing
    assert scene.queued == []
    view.apply(pose((0.2, -0.2, 0.5), (0.1, -0.2, 0.5), (0.0, 0.0, 0.5)))   # only the rig's pitch turned
    assert [m.name for m in scene.queued] == ["/rig/travel/elev/head"]


# --- Foxglove's 3D panel ----------------------------------------------------------------------

def wire_messages(prm: HeliParams, y, xhat):
    """The transforms and the scene the Foxglove server derives from one telemetry tick, decoded."""
    xh = [xhat[0], 0.0, xhat[1], 0.0, xhat[2], 0.0]
    tick = pack_telemetry(1.0, 1, 0, list(y), xh, [0.0] * 6, [0.5, 0.5], "lqr_i", "full", True)
    out = {m[1].schema_name: m[2] for m in rig_channels(prm, "default")("helilab/default/telemetry", tick, 10**18)}
    return (message_class(TF_SPEC.schema_data, TF_SPEC.schema_name).FromString(out[TF_SPEC.schema_name]),
            message_class(SCENE_SPEC.schema_data, SCENE_SPEC.schema_name).FromString(out[SCENE_SPEC.schema_name]))


def frames_in_world(tf) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    by_child = {t.child_frame_id: t for t in tf.transforms}
    world: dict[str, tuple[np.ndarray, np.ndarray]] = {"world": (np.eye(3), np.zeros(3))}

    def pose(frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame not in world:
            t = by_child[frame]
            r0, t0 = pose(t.parent_frame_id)
            q, v = t.rotation, t.translation
            world[frame] = (r0 @ quat_matrix((q.x, q.y, q.z), q.w), t0 + r0 @ np.array([v.x, v.y, v.z]))
        return world[frame]

    for child in by_child:
        pose(child)
    return world


FOXGLOVE_PRIMITIVES = {"base": ("base", "cylinders", 0), "column": ("column", "cylinders", 0),
                       "arm": ("arm", "cubes", 0), "counterweight": ("counterweight", "cylinders", 0),
                       "bar": ("head", "cubes", 0), "front_motor": ("front_motor", "cylinders", 0),
                       "front_rotor": ("front_motor", "cubes", 0), "back_motor": ("back_motor", "cylinders", 0),
                       "back_rotor": ("back_motor", "cubes", 0)}


@pytest.mark.parametrize("prm", RIGS, ids=["default", "small"])
@pytest.mark.parametrize("i", range(len(ANGLES)))
def test_foxglove_puts_the_parts_where_the_geometry_does(prm, i):
    y, xhat = ANGLES[i], ANGLES[(i + 1) % len(ANGLES)]            # the estimate's tree at other angles
    tf, scene = wire_messages(prm, y, xhat)
    world = frames_in_world(tf)
    geo = rig_geometry(prm)
    entities = {e.id: e for e in scene.entities}
    for prefix, angles in (("", y), (ESTIMATE, xhat)):
        want = expected(prm, angles)
        for joint, point in (("elevation", "pivot"), ("pitch", "head")):
            np.testing.assert_allclose(world[prefix + joint][1], want[point], rtol=0, atol=FLOAT32_QUAT)
        for name, (entity, kind, k) in FOXGLOVE_PRIMITIVES.items():
            if name == "base" and prefix:
                continue                                            # the estimate's ghost has no base
            ent = entities[prefix + entity]
            pos = getattr(ent, kind)[k].pose.position
            centre = np.array([pos.x, pos.y, pos.z])
            assert centre.tolist() == list(geo.parts[name].centre), name      # float64 on the wire
            r, t = world[ent.frame_id]
            np.testing.assert_allclose(t + r @ centre, want[name], rtol=0, atol=FLOAT32_QUAT, err_msg=name)
    for t in tf.transforms:                                         # offsets exact, rotations to float32
        joint = next(j for j in geo.joints if t.child_frame_id.endswith(j.name))
        assert (t.translation.x, t.translation.y, t.translation.z) == joint.offset
        angles = dict(zip(("pitch", "elevation", "travel"), xhat if t.child_frame_id.startswith(ESTIMATE) else y))
        q = t.rotation
        np.testing.assert_allclose(quat_matrix((q.x, q.y, q.z), q.w), rotation(joint.axis, angles[joint.name]),
                                   atol=1e-6)


# --- the camera's test picture ----------------------------------------------------------------

@pytest.fixture
def drawn(monkeypatch):
    """Every line and ellipse the picture draws, as (kind, points, fill)."""
    calls: list[tuple[str, list, object]] = []
    line, ellipse = ImageDraw.ImageDraw.line, ImageDraw.ImageDraw.ellipse

    def record_line(self, xy, fill=None, width=0, joint=None):
        calls.append(("line", list(xy), fill))
        return line(self, xy, fill=fill, width=width)

    def record_ellipse(self, xy, fill=None, outline=None, width=1):
        calls.append(("ellipse", list(xy), fill))
        return ellipse(self, xy, fill=fill, outline=outline, width=width)

    monkeypatch.setattr(ImageDraw.ImageDraw, "line", record_line)
    monkeypatch.setattr(ImageDraw.ImageDraw, "ellipse", record_ellipse)
    return calls


@pytest.mark.parametrize("prm", RIGS, ids=["default", "small"])
@pytest.mark.parametrize("angles", ANGLES)
def test_the_camera_draws_the_rig_where_the_geometry_puts_it(drawn, prm, angles):
    painter = render.RigPainter(prm, (640, 480))
    painter.frame(*angles, 7, 1.0)
    want = {k: np.array(painter.project(v)) for k, v in expected(prm, angles).items()}
    lines = [pts for kind, pts, fill in drawn if kind == "line" and fill == render.ARM]
    assert len(lines) == 2
    np.testing.assert_allclose(lines[0], [want["foot"], want["pivot"]], rtol=0, atol=1e-9)     # the column
    np.testing.assert_allclose(lines[1], [want["counterweight"], want["head"]], rtol=0, atol=1e-9)
    dots = {fill: np.mean(np.reshape(pts, (2, 2)), axis=0) for kind, pts, fill in drawn
            if kind == "ellipse" and fill is not None}
    np.testing.assert_allclose(dots[render.FRONT], want["front"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(dots[render.BACK], want["back"], rtol=0, atol=1e-9)
    cw = [v for colour, v in dots.items() if colour not in (render.FRONT, render.BACK)]
    assert len(cw) == 1
    np.testing.assert_allclose(cw[0], want["counterweight"], rtol=0, atol=1e-9)
