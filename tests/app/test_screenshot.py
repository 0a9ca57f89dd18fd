"""The README's and the docs' console screenshot, taken from a real page with the rig flying: into
``test-artifacts/console.png`` on every run, and over ``docs/console.png`` only when asked
(``HELILAB_UPDATE_DOCS=1``), so a test run never changes the checkout."""

from __future__ import annotations

import os

import imageio.v3 as iio

from backend.bus import keys
from tests.app.conftest import ARTIFACTS, ROOT, wait_until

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
    if os.environ.get("HELILAB_UPDATE_DOCS") == "1":
        SHOT.write_bytes(png)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "console.png").write_bytes(png)
