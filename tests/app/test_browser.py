"""The console in a real browser: Playwright drives Debian's headless Chromium against ``helilab up``."""

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from backend.bus import keys
from tests.labproc import ROOT, Client, free_port, helilab, stop

CHROMIUM = os.environ.get("HELILAB_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = ROOT / "test-artifacts"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]

playwright = pytest.importorskip("playwright.sync_api", reason="the test extra installs playwright")
if not Path(CHROMIUM).exists():  # .ci/run installs Debian's chromium; say so rather than pass
    pytest.fail(f"no Chromium at {CHROMIUM}: install Debian's chromium package", pytrace=False)


@pytest.fixture(scope="module")
def lab():
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = helilab("up", "--port", str(port), "--listen", endpoint)
    client = Client(endpoint)
    client.wait_alive()
    yield client, f"http://127.0.0.1:{port}"
    client.close()
    stop(up, timeout=20)


@pytest.fixture(scope="module")
def page(lab):
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1400, "height": 900})
        pg.goto(lab[1])
        pg.wait_for_selector("canvas", timeout=20000)
        pg.get_by_text("Tuning").first.wait_for(timeout=20000)
        pg.wait_for_timeout(1500)
        yield pg
        ARTIFACTS.mkdir(exist_ok=True)
        pg.screenshot(path=str(ARTIFACTS / "console.png"))
        browser.close()


def slider_of(pg, label: str, nth: int):
    lab = pg.locator("label", has_text=label).nth(nth)
    return pg.locator(f'[id="{lab.get_attribute("for")}"] [role=slider]')


def test_page_has_the_3d_view_and_the_controls(page):
    assert page.locator("canvas").count() >= 1
    for text in ("KILL", "Arm", "Apply", "Revert", "Reset to report", "Live plots", "Pitch [rad]"):
        assert page.get_by_text(text).first.is_visible(), text


def test_slider_and_apply_change_the_backend_gains(lab, page):
    client, _ = lab
    _, before = client.query(keys.RigKeys("default").config)
    page.get_by_text("LQR + I Q, R (Part 3 P3)").click()
    thumb = slider_of(page, "Q p (log10)", 1)
    thumb.focus()
    for _ in range(10):
        thumb.press("ArrowRight")            # +10 steps of 0.05 in log10: q_p x 3.16
    page.wait_for_timeout(800)
    assert "preview" in page.get_by_text("press").first.inner_text().lower()
    page.get_by_role("button", name="Apply").click()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        _, after = client.query(keys.RigKeys("default").config)
        if after["version"] > before["version"]:
            break
        time.sleep(0.2)
    q0, q1 = before["config"]["lqr_i"]["q"][0], after["config"]["lqr_i"]["q"][0]
    assert q1 == pytest.approx(q0 * 10 ** 0.5, rel=1e-6)
    assert after["design"]["lqr_i"]["K"][1][0] > before["design"]["lqr_i"]["K"][1][0]
    page.get_by_text("applied at tick").first.wait_for(timeout=5000)


def _red_gizmo_pixels(png: bytes) -> np.ndarray:
    """(row, col) of the joystick gizmo's red x-arrow pixels (imageio comes with viser)."""
    import imageio.v3 as iio

    rgb = iio.imread(png)[:, :, :3].astype(int)
    mask = (rgb[:, :, 0] > 180) & (rgb[:, :, 1] < 120) & (rgb[:, :, 2] < 120)
    return np.argwhere(mask)


def test_dragging_the_joystick_moves_the_reference(lab, page):
    client, _ = lab
    page.get_by_role("button", name="Top").click()
    page.wait_for_timeout(1500)
    # the 3D view left of the control panel, past the corner axes widget
    clip = {"x": 300, "y": 150, "width": 640, "height": 700}
    red = _red_gizmo_pixels(page.screenshot(clip=clip))
    assert len(red) > 20, "the joystick's x arrow was not found on the canvas"
    cy, cx = red.mean(axis=0)
    axis = np.linalg.svd(red - red.mean(axis=0))[2][0]          # the arrow's direction on screen
    x0, y0 = clip["x"] + cx, clip["y"] + cy
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 + axis[1] * 8 * k, y0 + axis[0] * 8 * k)
        page.wait_for_timeout(30)
    deadline = time.monotonic() + 3
    moved = False
    while time.monotonic() < deadline and not moved:
        tm = client.latest()
        moved = abs(tm.r[1]) > 0.05 and not tm.flags & 4       # edot_c from the stick, no deadman
        page.mouse.move(x0 + axis[1] * 80, y0 + axis[0] * 80)
        page.wait_for_timeout(50)
    page.mouse.up()
    assert moved, "the stick's reference never reached the backend"
    time.sleep(0.5)
    assert abs(client.latest().r[1]) < 1e-6            # spring return to centre on release
