"""The rig's geometry: the kinematics against hand-worked poses, the parts at today's sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from plant.geometry import (ROTOR_HEIGHT, frame_poses, part_centres, pivot_height, rig_geometry, rig_points,
                            rotation)
from plant.params import HeliParams

PRM = HeliParams()
L_H, L_C, L_P = PRM.l_h, PRM.l_c, PRM.l_p
H = L_H * math.sin(math.radians(29.5)) + 0.06      # the default rig's elevation axis height
Z_R = ROTOR_HEIGHT
C30, S30 = math.sqrt(3) / 2, 0.5
angle = st.floats(-3.2, 3.2, allow_nan=False)


def points(p_deg: float, e_deg: float, lam_deg: float) -> dict[str, np.ndarray]:
    return rig_points(rig_geometry(PRM), math.radians(p_deg), math.radians(e_deg), math.radians(lam_deg))


# (p, e, λ) [deg] -> point -> position [m], worked by hand from the frames' table
HAND = {
    (0, 0, 0): {"pivot": (0, 0, H), "head": (L_H, 0, H), "counterweight": (-L_C, 0, H),
                "front": (L_H, L_P, H), "back": (L_H, -L_P, H),
                "front_rotor": (L_H, L_P, H + Z_R), "back_rotor": (L_H, -L_P, H + Z_R)},
    (0, 30, 0): {"head": (L_H * C30, 0, H + L_H * S30), "counterweight": (-L_C * C30, 0, H - L_C * S30),
                 "front": (L_H * C30, L_P, H + L_H * S30),
                 "front_rotor": (L_H * C30 - Z_R * S30, L_P, H + L_H * S30 + Z_R * C30)},
    (0, 0, 90): {"head": (0, L_H, H), "counterweight": (0, -L_C, H), "front": (-L_P, L_H, H),
                 "back": (L_P, L_H, H), "front_rotor": (-L_P, L_H, H + Z_R)},
    (30, 0, 0): {"head": (L_H, 0, H), "front": (L_H, L_P * C30, H + L_P * S30),
                 "back": (L_H, -L_P * C30, H - L_P * S30),
                 "front_rotor": (L_H, L_P * C30 - Z_R * S30, H + L_P * S30 + Z_R * C30)},
    (0, 30, 90): {"head": (0, L_H * C30, H + L_H * S30), "front": (-L_P, L_H * C30, H + L_H * S30)},
    (0, -29.5, 0): {"head": (L_H * math.cos(math.radians(29.5)), 0, 0.06)},    # resting on its stand
}


@pytest.mark.parametrize("angles", list(HAND))
def test_the_kinematics_put_each_point_where_the_hand_worked_pose_does(angles):
    got = points(*angles)
    assert got["foot"].tolist() == [0.0, 0.0, 0.0]
    for name, want in HAND[angles].items():
        np.testing.assert_allclose(got[name], want, rtol=0, atol=1e-12, err_msg=f"{angles} {name}")


def test_positive_angles_turn_the_way_the_lab_counts_them():
    rest = points(0, 0, 0)
    assert points(0, 10, 0)["head"][2] > rest["head"][2]                 # +e lifts the head
    assert points(10, 0, 0)["front"][2] > rest["front"][2]               # +p lifts the front motor
    assert points(10, 0, 0)["back"][2] < rest["back"][2]
    assert points(0, 0, 10)["head"][1] > 0                               # +λ turns the head toward +y


@given(angle, angle, angle)
def test_the_rig_keeps_its_lengths_in_every_pose(p, e, lam):
    geo = rig_geometry(PRM)
    pts = rig_points(geo, p, e, lam)
    assert np.linalg.norm(pts["head"] - pts["pivot"]) == pytest.approx(L_H, abs=1e-12)
    assert np.linalg.norm(pts["counterweight"] - pts["pivot"]) == pytest.approx(L_C, abs=1e-12)
    assert np.linalg.norm(pts["front"] - pts["back"]) == pytest.approx(2 * L_P, abs=1e-12)
    assert pts["pivot"].tolist() == [0.0, 0.0, pivot_height(PRM)]
    for name, (r, _t) in frame_poses(geo, p, e, lam).items():
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12, err_msg=name)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    centres = part_centres(geo, p, e, lam)
    np.testing.assert_allclose(centres["front_rotor"], pts["front_rotor"], atol=1e-15)
    np.testing.assert_allclose(centres["counterweight"], pts["counterweight"], atol=1e-15)


def test_a_turn_about_a_coordinate_axis_is_exact():
    c, s = math.cos(0.3), math.sin(0.3)
    assert rotation((0.0, 0.0, 1.0), 0.3).tolist() == [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    assert rotation((0.0, -1.0, 0.0), 0.3).tolist() == [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]
    assert rotation((1.0, 0.0, 0.0), 0.3).tolist() == [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]


def test_the_default_rig_has_todays_parts():
    """Every drawing shows these (frame, shape, size, centre): the numbers the scenes had."""
    geo = rig_geometry(PRM)
    assert geo.pivot_height == pytest.approx(0.66 * math.sin(math.radians(29.5)) + 0.06, abs=1e-15)
    h = geo.pivot_height
    want = {
        "base": ("world", "cylinder", (0.32, 0.32, 0.04), (0, 0, 0.02)),
        "column": ("travel", "cylinder", (0.05, 0.05, h), (0, 0, h / 2)),
        "arm": ("elevation", "box", (1.12, 0.025, 0.025), (0.1, 0, 0)),
        "counterweight": ("elevation", "cylinder", (0.1, 0.1, 0.12), (-0.46, 0, 0)),
        "bar": ("pitch", "box", (0.05, 0.35, 0.03), (0, 0, 0)),
        "front_motor": ("pitch", "cylinder", (0.05, 0.05, 0.07), (0, 0.175, 0.035)),
        "back_motor": ("pitch", "cylinder", (0.05, 0.05, 0.07), (0, -0.175, 0.035)),
        "front_rotor": ("pitch", "box", (0.203, 0.022, 0.004), (0, 0.175, 0.075)),
        "back_rotor": ("pitch", "box", (0.203, 0.022, 0.004), (0, -0.175, 0.075)),
    }
    assert set(geo.parts) == set(want)
    for name, (frame, shape, size, centre) in want.items():
        part = geo.parts[name]
        assert (part.frame, part.shape) == (frame, shape), name
        np.testing.assert_allclose(part.size, size, rtol=0, atol=1e-15, err_msg=name)
        np.testing.assert_allclose(part.centre, centre, rtol=0, atol=1e-15, err_msg=name)
    assert geo.parts["counterweight"].turn == ((0.0, 1.0, 0.0), math.pi / 2)   # its axis along the arm
    assert [(j.name, j.parent, j.offset, j.axis) for j in geo.joints] == [
        ("travel", "world", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        ("elevation", "travel", (0.0, 0.0, h), (0.0, -1.0, 0.0)),
        ("pitch", "elevation", (0.66, 0.0, 0.0), (1.0, 0.0, 0.0))]


def test_parts_follow_the_rig_file():
    small = rig_geometry(HeliParams(l_h=0.5, l_c=0.3, l_p=0.1))
    assert small.parts["arm"].size[0] == pytest.approx(0.8)
    assert small.parts["arm"].centre[0] == pytest.approx(0.1)
    assert small.parts["bar"].size[1] == pytest.approx(0.2)
    assert small.parts["counterweight"].centre == (-0.3, 0.0, 0.0)
    assert small.joints[2].offset == (0.5, 0.0, 0.0)
