"""The tuning panel as a TA uses it: edit, preview, Apply; a second browser follows."""

from __future__ import annotations

import time

import pytest

from backend.bus import keys
from tests.app.conftest import open_console, slider_thumb, wait_until


def test_page_has_the_3d_view_and_the_controls(page):
    assert page.locator("canvas").count() >= 1
    for text in ("KILL", "Arm", "Take off", "Land", "Apply", "Revert", "Reset to report", "Live plots",
                 "Pitch [rad]"):
        assert page.get_by_text(text).first.is_visible(), text


def test_slider_and_apply_change_the_backend_gains(lab, page):
    client = lab.client
    _, before = client.query(keys.RigKeys("default").config)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    thumb = slider_thumb(page, "Q p (log10)", 1)
    thumb.focus()
    for _ in range(10):
        thumb.press("ArrowRight")            # +10 steps of 0.05 in log10: q_p x 3.16
    page.get_by_text("press").first.wait_for(timeout=10000)
    assert "preview" in page.get_by_text("press").first.inner_text().lower()
    page.get_by_role("button", name="Apply").click()
    wait_until(lambda: client.query(keys.RigKeys("default").config)[1]["version"] > before["version"],
               what="a new configuration version")
    _, after = client.query(keys.RigKeys("default").config)
    q0, q1 = before["config"]["lqr_i"]["q"][0], after["config"]["lqr_i"]["q"][0]
    assert q1 == pytest.approx(q0 * 10 ** 0.5, rel=1e-6)
    assert after["design"]["lqr_i"]["K"][1][0] > before["design"]["lqr_i"]["K"][1][0]
    page.get_by_text("applied at tick").first.wait_for(timeout=5000)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
