"""The docs' screenshots, taken from real pages: the console with the rig flying and the tuning
panel with its pole map and predicted step. Into ``test-artifacts/`` on every run, and over
``docs/*.png`` only when asked (``HELILAB_UPDATE_DOCS=1``), so a test run never changes the checkout."""

from __future__ import annotations

import imageio.v3 as iio

from backend.bus import keys
from tests.app.conftest import ROOT, keep_shot, wait_until

SHOT = ROOT / "docs" / "console.png"


def test_screenshot_of_the_console_flying(lab, page):
    k = keys.RigKeys("default")
    lab.client.put(k.arm, {})
    try:
        lab.client.hold(k.joystick, {"x": 0.2, "y": -0.7, "held": True}, 4.0)
        wait_until(lambda: "armed" in page.locator(".helilab-status").first.inner_text().lower(), what="armed")
        png = page.screenshot()
    finally:
        lab.client.put(k.kill, {})
    img = iio.imread(png)
    assert img.shape[:2] == (800, 1280)
    assert len({tuple(px) for px in img[::40, ::40, :3].reshape(-1, 3)}) > 20, "a blank page"
    keep_shot(png, SHOT.name)


def test_screenshot_of_the_tuning_panel(page):
    """The LQR + I weights open, the pole map and the predicted step beneath, as a TA sees them."""
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    try:
        page.get_by_text("Q p log10").nth(1).scroll_into_view_if_needed()
        page.get_by_text("Apply", exact=True).first.wait_for()
        page.wait_for_timeout(800)
        png = page.screenshot()
    finally:
        page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    img = iio.imread(png)
    assert len({tuple(px) for px in img[::40, ::40, :3].reshape(-1, 3)}) > 20, "a blank page"
    keep_shot(png, "tuning.png")
