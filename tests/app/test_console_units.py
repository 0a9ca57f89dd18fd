"""The console's pure parts, without a browser: stick geometry and mapping, badges, pole map, tables."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.console.link import MANOEUVRES
from app.console.polemap import nice_step, pole_map_svg
from app.console.scene import CAMERA_PRESETS
from app.console.status import COLOURS, Badge, Limits, badges, bar_html
from app.console.stick import camera_basis, deflection, pad_place, pad_pose, slew
from app.console.tuning import error_text, matrix_table
from backend.control.faults import F_DEADMAN, F_KILLED, F_SATURATED

FOV = math.radians(75)


def project(point: np.ndarray, pos, look, fov: float, aspect: float) -> tuple[float, float]:
    """Normalised device coordinates of a world point for a pinhole camera (z up)."""
    R = camera_basis(np.array(pos), np.array(look), np.array([0.0, 0.0, 1.0]))
    d = R.T @ (point - np.array(pos))
    depth = -d[2]
    half = math.tan(fov / 2)
    return d[0] / depth / (half * aspect), d[1] / depth / half


@pytest.mark.parametrize("preset", list(CAMERA_PRESETS))
@pytest.mark.parametrize("aspect", [1280 / 800, 390 / 844])
def test_the_pad_sits_where_it_is_placed_in_every_preset(preset, aspect):
    pos, look = CAMERA_PRESETS[preset]
    place = pad_place(aspect)
    centre, wxyz, radius = pad_pose(np.array(pos), np.array(look), np.array([0.0, 0.0, 1.0]), FOV, aspect, place)
    nx, ny = project(centre, pos, look, FOV, aspect)
    assert (nx, ny) == pytest.approx(place.ndc, abs=1e-9)
    assert abs(nx) + place.radius * 2 / aspect <= 1.0 and abs(ny) + place.radius * 2 <= 1.0  # on screen
    assert np.linalg.norm(wxyz) == pytest.approx(1.0)
    assert radius > 0


@given(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1), st.floats(0, 1))
def test_deflection_is_within_the_unit_square_and_points_the_drag_s_way(u0, v0, u1, v1):
    x, y = deflection((u0, v0), (u1, v1), 1280, 800, 0.13)
    assert -1 <= x <= 1 and -1 <= y <= 1
    if abs(u1 - u0) > 1e-6:
        assert math.copysign(1, x) == math.copysign(1, u1 - u0)
    if abs(v1 - v0) > 1e-6:
        assert math.copysign(1, y) == math.copysign(1, v1 - v0)     # down the screen is +y


def test_deflection_saturates_past_the_edge_and_ignores_nan():
    assert deflection((0.5, 0.5), (0.9, 0.1), 1280, 800, 0.13) == (1.0, -1.0)
    assert deflection((0.5, 0.5), (float("nan"), 0.5), 1280, 800, 0.13) == (0.0, 0.0)


def test_slew_limits_each_axis_step():
    assert slew((0.0, 0.0), (1.0, -1.0), 0.05) == pytest.approx((0.05, -0.05))
    assert slew((0.98, 0.0), (1.0, 0.0), 0.05) == pytest.approx((1.0, 0.0))


def test_each_state_has_its_own_badge_colour_and_words():
    lim = Limits(e_top=0.5, pitch=0.5)
    st_ = {"armed": True, "manoeuvre": "takeoff"}
    got = badges(st_, F_DEADMAN | F_SATURATED, True, {}, {"recording": True}, (0.6, 0.6, 0.0), lim)
    kinds = [b.kind for b in got]
    assert kinds == ["armed", "deadman", "saturating", "soft limit", "manoeuvre", "recording"]
    assert badges({"armed": True}, F_KILLED, True, {}, {}, None, lim)[0].kind == "killed"
    assert badges({}, 0, False, {}, {}, None, lim) == [Badge("no telemetry", "NO TELEMETRY")]
    assert len({c for c, _ in COLOURS.values()}) == len(COLOURS)
    html = bar_html(got, "rig <x>")
    assert "&lt;x&gt;" in html and all(ord(ch) < 0x2000 for ch in html)


def test_pole_map_is_linear_with_round_ticks():
    assert nice_step(100) in (20, 25, 50) and nice_step(7) in (1, 2)
    svg = pole_map_svg([("cl", "#00f", [[-3.0, 1.0], [-3.0, -1.0]]), ("ob", "#f80", [[-95.0, 0.0]])])
    assert 'data-axes="linear"' in svg and 'data-region="stable"' in svg and "log" not in svg
    assert pole_map_svg([("cl", "#00f", [[float("nan"), 0.0]])]).endswith("</svg>")


def test_tables_and_errors_name_rows_columns_and_the_entry():
    t = matrix_table("K", [[0, 0, 22.36], [4.47, 5.05, 1e-15]], ("Ṽs", "Ṽd"), ("p", "pdot", "edot"))
    assert "<th>Ṽd</th>" in t and "<th>edot</th>" in t and "<td>0</td>" in t
    msg = error_text({"code": "r_not_pd", "field": "lqr.r", "message": "R is singular"}, "nothing changed")
    assert msg.startswith("**R of LQR")
    assert MANOEUVRES == ("takeoff", "land", "cancel")
