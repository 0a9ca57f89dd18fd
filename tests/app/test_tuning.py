"""The tuning panel as a TA uses it: edit, preview, Apply; a second browser follows."""

from __future__ import annotations

import math
import time

import pytest

from backend.bus import keys
from tests.app.conftest import number_box, open_console, slider_thumb, wait_until


def test_page_has_the_3d_view_and_the_controls(page):
    assert page.locator("canvas").count() >= 1
    for text in ("KILL", "Arm", "Take off", "Land", "Apply", "Revert", "Reset to report", "Live plots",
                 "Pitch [rad]"):
        assert page.get_by_text(text).first.is_visible(), text


def test_slider_and_apply_change_the_backend_gains(lab, page):
    client = lab.client
    _, before = client.query(keys.RigKeys("default").config)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    thumb = slider_thumb(page, "Q p log10", 1)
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
    assert q1 == pytest.approx(q0 * 10 ** 0.5, rel=1e-3)       # the slider's value, to 4 digits
    assert float(number_box(page, "Q p", 1).input_value()) == pytest.approx(q1)   # the box shows it
    assert after["design"]["lqr_i"]["K"][1][0] > before["design"]["lqr_i"]["K"][1][0]
    page.get_by_text("applied at tick").first.wait_for(timeout=5000)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()


def config(lab) -> dict:
    return lab.client.query(keys.RigKeys("default").config)[1]


def type_into(box, text: str) -> None:
    box.click()
    box.fill(text)
    box.press("Enter")


def test_weights_are_typed_as_numbers_and_bad_ones_refused(lab, page):
    page.get_by_text("LQR Q, R (Part 3 P2)").click()
    try:
        before = config(lab)
        type_into(number_box(page, "R Vd"), "-1")
        msg = page.locator("p", has_text="refused").first
        msg.wait_for(timeout=10000)
        assert "R Vd" in msg.inner_text()
        assert config(lab)["version"] == before["version"]
        type_into(number_box(page, "R Vs"), "0.2")
        page.get_by_text("press").first.wait_for(timeout=10000)
        # the log slider beside it follows the typed value
        wait_until(lambda: abs(float(number_box(page, "R Vs log10").input_value()) - math.log10(0.2)) < 0.03,
                   what="the slider following the box")
        page.get_by_role("button", name="Apply").click()
        wait_until(lambda: config(lab)["version"] > before["version"], what="applied")
        assert config(lab)["config"]["lqr"]["r"][0] == pytest.approx(0.2, rel=1e-9)
    finally:
        page.get_by_text("LQR Q, R (Part 3 P2)").click()


def test_gains_are_labelled_tables_and_the_pole_map_is_linear(page):
    k = page.locator('table[data-matrix="K"]').first
    k.wait_for(timeout=10000)
    heads = k.locator("th").all_inner_texts()
    for name in ("Ṽs", "Ṽd", "p", "pdot", "edot"):
        assert name in heads, heads
    assert page.locator('table[data-matrix="P"]').count() >= 1
    svg = page.locator('svg[data-axes="linear"]').first
    assert svg.locator('[data-region="stable"]').count() == 1
    # the estimator is the filtered derivative: no observer gains, no observer poles
    assert page.locator('table[data-matrix^="L"]').count() == 0
    assert "observer" not in svg.text_content()


def test_custom_outputs_y_e_p_is_refused_with_its_reason(lab, page):
    page.get_by_text("Observer (Part 4)").click()
    try:
        page.locator("label", has_text="Estimator").first.wait_for()
        est = page.locator(f'[id="{page.locator("label", has_text="Estimator").first.get_attribute("for")}"]')
        est.click()
        page.get_by_role("option", name="observer, custom y").click()
        page.get_by_text("press").first.wait_for(timeout=10000)
        page.get_by_label("custom y has λ").uncheck()
        msg = page.locator("p", has_text="rank 4 of 6").first
        msg.wait_for(timeout=15000)
        assert "custom y" in msg.inner_text()                  # the error names the entry at fault
    finally:
        page.get_by_role("button", name="Revert").click()
        page.get_by_text("Observer (Part 4)").click()


def test_reset_to_report_fills_the_draft_and_needs_apply(lab, page):
    before = config(lab)
    page.get_by_role("button", name="Reset to report").click()
    page.get_by_text("draft set to the report").first.wait_for(timeout=10000)
    time.sleep(0.5)
    assert config(lab)["version"] == before["version"], "Reset applied without Apply"
    page.get_by_role("button", name="Apply").click()
    wait_until(lambda: config(lab)["version"] > before["version"], what="applied")
    assert config(lab)["config"]["lqr"]["r"] == pytest.approx([0.1, 1.0])
