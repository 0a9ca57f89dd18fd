"""The tuning panel as a TA uses it: edit, preview, Apply; a second browser follows."""

from __future__ import annotations

import math
import re
import time

import pytest

from app.console.tuning import read_weight
from backend.bus import keys
from tests.app.conftest import number_box, open_console, slider_thumb, wait_until


def test_page_has_the_3d_view_and_the_controls(page):
    assert page.locator("canvas").count() >= 1
    for text in ("KILL", "Arm", "Take off", "Land", "Apply", "Revert", "Reset to report", "Live plots",
                 "Pitch [rad]"):
        assert page.get_by_text(text, exact=True).first.is_visible(), text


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
    assert float(weight_box(page, "Q p", 1).input_value()) == pytest.approx(q1)   # the box shows it
    assert after["design"]["lqr_i"]["K"][1][0] > before["design"]["lqr_i"]["K"][1][0]
    page.get_by_text("applied at tick").first.wait_for(timeout=5000)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()


def weight_box(pg, label: str, nth: int = 0):
    """The text box of the ``nth`` weight (or any text entry) labelled exactly ``label``."""
    lab = pg.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).nth(nth)
    return lab.locator("xpath=ancestor::*[.//input][1]").locator("input").first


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
        type_into(weight_box(page, "R Vd"), "-1")
        msg = page.locator("p", has_text="refused").first
        msg.wait_for(timeout=10000)
        assert "R Vd" in msg.inner_text()
        assert config(lab)["version"] == before["version"]
        type_into(weight_box(page, "R Vs"), "0.2")
        page.get_by_text("press").first.wait_for(timeout=10000)
        # the log slider beside it follows the typed value
        wait_until(lambda: abs(float(number_box(page, "R Vs log10").input_value()) - math.log10(0.2)) < 0.03,
                   what="the slider following the box")
        page.get_by_role("button", name="Apply").click()
        wait_until(lambda: config(lab)["version"] > before["version"], what="applied")
        assert config(lab)["config"]["lqr"]["r"][0] == pytest.approx(0.2, rel=1e-9)
    finally:
        page.get_by_text("LQR Q, R (Part 3 P2)").click()


@pytest.mark.parametrize("text,positive,ok,final", [
    ("0.2", True, True, False), ("1e-3", True, True, False), ("0", False, True, False),
    ("abc", True, False, True), ("1a2", False, False, True), ("-1", False, False, True), ("nan", True, False, True),
    ("inf", False, False, True), ("9" * 40, False, False, True),
    ("", True, False, False), ("1e-", True, False, False), ("0", True, False, False), ("0.", True, False, False),
])
def test_a_typed_weight_is_a_weight_an_unfinished_entry_or_refused(text, positive, ok, final):
    value, problem, is_final = read_weight(text, positive)
    assert (problem == "") == ok and is_final == final
    if ok:
        assert math.isfinite(value) and value >= 0 and (value > 0 or not positive)


def test_text_that_is_no_number_is_refused_and_an_unfinished_one_holds_apply(lab, page):
    page.get_by_text("LQR Q, R (Part 3 P2)").click()
    try:
        before = config(lab)
        box = weight_box(page, "Q p")
        was = box.input_value()
        type_into(box, "abc")
        msg = page.locator("p", has_text="not a number").first
        msg.wait_for(timeout=10000)
        assert "Q p of LQR" in msg.inner_text() and "abc" in msg.inner_text()
        wait_until(lambda: box.input_value() == was, what="the box showing the draft's value again")
        type_into(weight_box(page, "R Vs"), "0")            # on the way to 0.5, say: not applied yet
        page.locator("p", has_text="Apply waits").first.wait_for(timeout=10000)
        page.get_by_role("button", name="Apply").click()
        page.locator("p", has_text="Apply refused").first.wait_for(timeout=10000)
        time.sleep(0.5)
        assert config(lab)["version"] == before["version"], "applied while a box held no valid weight"
    finally:
        page.get_by_role("button", name="Revert").click()
        page.get_by_text("LQR Q, R (Part 3 P2)").click()


def step_legend(pg) -> list[str]:
    js = """() => Object.values(window.__viserTestpoints?.uplots || {}).map(({chart: u}) =>
        [u.root.querySelector(".u-title")?.innerText, [...u.root.querySelectorAll(".u-legend .u-label")]
         .map(e => e.innerText)])"""
    return next((labels for title, labels in pg.evaluate(js) if title.startswith("Predicted")), [])


def test_the_preview_names_each_curve_over_the_active_design(lab, page):
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    try:
        type_into(weight_box(page, "Q p", 1), "30")
        page.get_by_text("press").first.wait_for(timeout=10000)
        want = ["draft: p from p_c", "draft: ė from ė_c", "active: p from p_c", "active: ė from ė_c"]
        wait_until(lambda: step_legend(page)[1:] == want, timeout=10, what=f"the step legend {want}")
    finally:
        page.get_by_role("button", name="Revert").click()
        page.get_by_text("LQR + I Q, R (Part 3 P3)").click()


def choose_estimator(pg, label: str) -> None:
    est = pg.locator(f'[id="{pg.locator("label", has_text="Estimator").first.get_attribute("for")}"]')
    est.click()
    pg.get_by_role("option", name=label).click()


def test_an_observer_shows_its_gains_and_poles_and_a_bad_pole_is_named(lab, page):
    try:
        choose_estimator(page, "observer y = (p, e, λ)")
        page.locator('table[data-matrix^="L"]').first.wait_for(timeout=15000)
        heads = page.locator('table[data-matrix^="L"]').first.locator("th").all_inner_texts()
        for name in ("ṗ", "λ̇", "p", "e", "λ"):
            assert name in heads, heads
        wait_until(lambda: "observer" in page.locator('svg[data-axes="linear"]').first.text_content(),
                   what="observer poles on the pole map")
        page.get_by_text("Observer (Part 4)").click()
        type_into(weight_box(page, "poles y=(p,e,λ)"), "1, -2, -3, -4, -5, -6")     # one unstable pole
        msg = page.locator("p", has_text="nothing changed").first
        msg.wait_for(timeout=15000)
        assert "poles y=(p,e,λ)" in msg.inner_text(), msg.inner_text()
    finally:
        page.get_by_role("button", name="Revert").click()
        if page.get_by_text("custom y has p").first.is_visible():
            page.get_by_text("Observer (Part 4)").click()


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
