"""The 3D panel's channels: the joint tree's geometry, and how often transforms and scene are derived."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from backend.bus.telemetry import pack_telemetry
from backend.foxglove.rig import ESTIMATE, SCENE_SPEC, TF_SPEC, joint_poses, quat, rig_channels, rig_scene
from plant.geometry import pivot_height
from plant.params import HeliParams

PRM = HeliParams()
angle = st.floats(-3.0, 3.0, allow_nan=False)


def rotate(q, v):
    """Rotate vector v by unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def to_world(poses, point):
    """A point given in the last frame of the chain, expressed in world coordinates."""
    v = np.asarray(point, dtype=float)
    for _parent, _child, t, q in reversed(poses):
        v = rotate(q, v) + np.asarray(t)
    return v


@given(angle, angle, angle)
def test_head_sits_where_the_joint_angles_put_it(p, e, lam):
    poses = joint_poses(PRM, p, e, lam)
    assert [(a, b) for a, b, _, _ in poses] == [("world", "travel"), ("travel", "elevation"), ("elevation", "pitch")]
    for *_, q in poses:
        assert math.isclose(sum(c * c for c in q), 1.0, rel_tol=1e-6)        # float32 components
    head = to_world(poses, (0, 0, 0))
    h = pivot_height(PRM)
    expected = (PRM.l_h * math.cos(e) * math.cos(lam), PRM.l_h * math.cos(e) * math.sin(lam),
                h + PRM.l_h * math.sin(e))
    np.testing.assert_allclose(head, expected, atol=1e-6)                     # a micrometre


def test_positive_angles_turn_the_way_the_lab_counts_them():
    h = pivot_height(PRM)
    assert to_world(joint_poses(PRM, 0, 0.3, 0), (0, 0, 0))[2] > h              # +e lifts the head
    front = to_world(joint_poses(PRM, 0.2, 0, 0), (0, PRM.l_p, 0))
    assert front[2] > h                                                          # +p lifts the front motor (+y)
    assert to_world(joint_poses(PRM, 0, 0, 0.5), (0, 0, 0))[1] > 0              # +λ turns toward +y
    rest = to_world(joint_poses(PRM, 0, -PRM.e_off, 0), (0, 0, 0))
    assert rest[2] == pytest.approx(0.06)                                        # head on its stand at e = -e_off
    assert quat((0, 0, 1), 0.0) == (0.0, 0.0, 0.0, 1.0)


def _tick(k: int, dt: float = 0.002, y=(0.01, 0.1, 0.2)) -> bytes:
    return pack_telemetry(k * dt, k, 0, list(y), [0.0] * 6, [0.0] * 6, [0.5, 0.5], "lqr_i", "full", True)


def test_transforms_at_30_hz_of_loop_time_and_the_scene_every_5_s():
    derive = rig_channels(PRM, "default")
    base = 1_700_000_000_000_000_000
    out = [m for k in range(6000) for m in derive("helilab/default/telemetry", _tick(k), base + k * 2_000_000)]
    tf = [m for m in out if m[0] == "helilab/default/tf"]
    scene = [m for m in out if m[0] == "helilab/default/scene"]
    assert len(tf) == 360 and all(m[1] is TF_SPEC for m in tf)                  # 12 s at 30 Hz
    assert np.all(np.diff([m[3] for m in tf]) <= 34_000_000)                   # never a gap over 1/30 s
    assert len(scene) == 3 and all(m[1] is SCENE_SPEC for m in scene)           # at 0, 5 and 10 s
    assert [m[3] for m in tf] == sorted(m[3] for m in tf) and tf[0][3] == base
    assert derive("helilab/default/status", b"{}", base) == []
    assert derive("helilab/default/telemetry", b"\x00\x01\x00\x00garbage", base) == []


def test_non_finite_angles_give_no_transform():
    derive = rig_channels(PRM, "default")
    out = derive("helilab/default/telemetry", _tick(0, y=(math.nan, 0.1, 0.2)), 1)
    assert [m[0] for m in out] == ["helilab/default/scene"]


def test_scene_is_sized_from_the_rig_file():
    small = HeliParams(l_h=0.5, l_c=0.3, l_p=0.1)
    assert len(rig_scene(small, 0).encode()) > 0
    assert rig_scene(small, 0).encode() != rig_scene(PRM, 0).encode()
    assert ESTIMATE.endswith("/")
