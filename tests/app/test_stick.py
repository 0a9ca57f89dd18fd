"""The pilot's stick as a person uses it: drags in every camera preset and on a phone, the keys,
and a frozen page releasing the stick (console side of the deadman), all seen on the bus."""

from __future__ import annotations

import math
import random
import time

import numpy as np
import pytest

from app.console.scene import CAMERA_PRESETS
from backend.control.signals import R_EDOTC
from tests.app.conftest import PHONE, open_console, slider_thumb, wait_until
from tests.app.pilot import (
    Finger,
    knob_is_drawn,
    pad_on_screen,
    view_moved,
    view_pixels,
)


def _judge(held: list[dict], want: tuple[float, float]) -> list[str]:
    """What is wrong with the held messages of a drag that asked for ``want`` (in pad radii)."""
    if not held:
        return ["nothing held reached the bus"]
    wrong = []
    for axis, w in zip(("x", "y"), want):
        got = max((m[axis] for m in held), key=abs)
        if abs(got) > 1.0:
            wrong.append(f"{axis} = {got} beyond ±1")
        if abs(w) > 0.25 and (math.copysign(1, got) != math.copysign(1, w) or abs(got) < 0.1):
            wrong.append(f"{axis} wanted {w:+.2f}, got {got:+.2f}")
        if abs(w) > 1.2 and abs(got) != pytest.approx(1.0, abs=1e-6):
            wrong.append(f"{axis} past the edge should saturate at ±1, got {got:+.3f}")
    return wrong


def drags(lab, pg, n: int = 20, touch: bool = False) -> list[str]:
    """``n`` drags in seeded directions; returns what went wrong (empty: all moved the intended way).

    Each drag is held until the bus shows the intended stick (or 3 s pass), as a pilot holds a
    stick until the rig answers; then it is released and must spring back to the centre.
    """
    cx, cy, r = pad_on_screen(pg)
    w, h = pg.viewport_size["width"], pg.viewport_size["height"]
    rng = random.Random(7)
    wrong = []
    finger = Finger(pg, touch)
    try:
        for i in range(n):
            ang = rng.uniform(0, 2 * math.pi)
            mag = 2.0 if i % 4 == 0 else rng.uniform(0.45, 0.9)      # every 4th drag far past the edge
            dx, dy = mag * r * math.cos(ang), mag * r * math.sin(ang)
            dx, dy = float(np.clip(cx + dx, 2, w - 2) - cx), float(np.clip(cy + dy, 2, h - 2) - cy)  # in the page
            want = (dx / r, dy / r)
            t0 = time.monotonic()
            finger.down(cx, cy)
            finger.move(cx + dx / 2, cy + dy / 2)
            finger.move(cx + dx, cy + dy)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                if not _judge([m for m in lab.spy.since("cmd/joystick", t0) if m["held"]], want):
                    break
                pg.wait_for_timeout(40)
            finger.up()
            t_up = time.monotonic()
            wrong += [f"drag {i}: {e}" for e in _judge([m for m in lab.spy.since("cmd/joystick", t0)
                                                         if m["held"]], want)]
            try:      # springs back: a release (held false, centred) follows the lift
                lab.spy.wait("cmd/joystick", lambda m: not m["held"] and m["x"] == 0 and m["y"] == 0, t_up, 2.0)
            except AssertionError:
                wrong.append(f"drag {i}: no release after the drag")
    finally:
        finger.close()
    return wrong


@pytest.fixture(scope="module")
def pilot(page):
    """The module's page with the plots folded away (the pilot's view; and cheaper to draw)."""
    page.get_by_text("Live plots", exact=True).click()
    yield page
    page.get_by_text("Live plots", exact=True).click()


# twenty in the view a page opens with, eight in each other preset (where the pad follows the
# camera the same way): the same seeded directions, every fourth far past the edge
DRAGS = {preset: 20 if preset == "Three-quarter" else 8 for preset in CAMERA_PRESETS}


@pytest.mark.parametrize("preset", list(CAMERA_PRESETS))
def test_drags_in_each_camera_preset(lab, pilot, preset):
    page = pilot
    page.get_by_role("button", name=preset).click()
    page.wait_for_timeout(900)                     # the camera moves, the pad follows it
    cx, cy, r = pad_on_screen(page)
    assert knob_is_drawn(page, cx, cy, r), f"no stick drawn at ({cx:.0f}, {cy:.0f}) in {preset}"
    wrong = drags(lab, page, DRAGS[preset])
    assert not wrong, "\n".join(wrong)


def test_a_full_forward_drag_climbs_and_right_pitches_right(lab, page):
    page.get_by_role("button", name="Front").click()
    page.wait_for_timeout(900)
    cx, cy, r = pad_on_screen(page)
    t0 = time.monotonic()
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + 0.6 * r, cy - 2 * r, steps=5)
    deadline = time.monotonic() + 3
    ref = None
    while time.monotonic() < deadline:
        tm = lab.client.latest()
        # the rig rests on the table: the controller climbs at once, while its pitch command waits
        # for the lift-off (the table logic), so "right" is read from the stick message itself
        right = [m for m in lab.spy.since("cmd/joystick", t0) if m.get("held") and m["x"] > 0.3 and m["y"] < -0.9]
        if tm.r[R_EDOTC] > 0.1 and right:
            ref = tm.r
            break
        page.mouse.move(cx + 0.6 * r + (1 if ref is None else 0), cy - 2 * r)
        page.wait_for_timeout(50)
    page.mouse.up()
    assert ref is not None, "the reference never climbed and pitched right"


def test_twenty_touch_drags_on_a_phone_with_kill_beside_the_pad(lab, browser):
    pg = open_console(browser, lab.url, **PHONE)
    try:
        cx, cy, r = pad_on_screen(pg)
        assert knob_is_drawn(pg, cx, cy, r), "no stick on the phone's screen"
        kill = pg.get_by_role("button", name="KILL", exact=False).first
        assert kill.is_visible()
        kb = kill.bounding_box()
        assert kb["y"] + kb["height"] <= 844 and kb["y"] >= 0, "KILL is off screen"
        wrong = drags(lab, pg, 20, touch=True)
        assert not wrong, "\n".join(wrong)
    finally:
        pg.context.close()


def test_keys_fly_the_stick_and_space_kills_and_never_move_the_camera(lab, page):
    page.mouse.click(640, 150)                     # focus the view, off the pad
    page.wait_for_timeout(500)
    before = view_pixels(page)                     # the rig disarmed on its table: nothing moves
    t0 = time.monotonic()
    for key in ("w", "q", "ArrowUp"):             # the toolkit's own camera keys, the stick's first
        for _ in range(20):                        # a held key repeats, as the keyboard does
            page.keyboard.down(key)
            page.wait_for_timeout(50)
        page.keyboard.up(key)
    held = [m for m in lab.spy.since("cmd/joystick", t0) if m["held"]]
    assert held and min(m["y"] for m in held) == pytest.approx(-1.0), held[-3:]
    # the key's deflection lapses after its last repeat; then an arrow key on a focused slider
    # moves the slider only: the stick stays released, the view where it was
    lab.spy.wait("cmd/joystick", lambda m: not m["held"], time.monotonic(), 3.0)
    page.wait_for_timeout(800)                     # the knob back at the centre, drawn
    assert view_moved(before, view_pixels(page)) < 0.01, "W, Q or an arrow moved the 3D camera"
    page.get_by_text("Tuning", exact=True).first.wait_for()
    thumb = slider_thumb(page, "Window [s]")
    folded = not thumb.is_visible()               # the module's pilot folds the plots away
    if folded:
        page.get_by_text("Live plots", exact=True).click()
        thumb.wait_for(state="visible")
    try:
        value = thumb.get_attribute("aria-valuenow")
        thumb.focus()
        t_arrow = time.monotonic()
        thumb.press("ArrowRight")
        wait_until(lambda: thumb.get_attribute("aria-valuenow") != value, 5, "the slider's own arrow")
        thumb.press("ArrowLeft")
        time.sleep(0.5)
    finally:
        if folded:
            page.get_by_text("Live plots", exact=True).click()
    assert not any(m["held"] for m in lab.spy.since("cmd/joystick", t_arrow)), "an arrow key flew the stick"
    assert view_moved(before, view_pixels(page)) < 0.01, "a slider's arrow moved the 3D camera"
    page.mouse.click(640, 150)
    t1 = time.monotonic()
    page.keyboard.press("Space")
    lab.spy.wait("cmd/kill", lambda m: True, t1, 3.0)


def test_a_frozen_page_releases_the_stick(lab, browser):
    """The release comes from the console, not the page: it must come, within the spy's 2 s, and
    stay. How fast is printed, not asserted: a shared machine's load decides it, not the console
    (``bench_faults.py`` times the bus-side release against its 0.5 s target)."""
    pg = open_console(browser, lab.url)
    try:
        cx, cy, r = pad_on_screen(pg)
        pg.mouse.move(cx, cy)
        pg.mouse.down()
        pg.mouse.move(cx, cy - 0.8 * r, steps=5)
        t0 = time.monotonic()
        lab.spy.wait("cmd/joystick", lambda m: m["held"] and m["y"] < -0.3, t0 - 1.0, 3.0)
        pg.wait_for_timeout(700)
        t_still = time.monotonic()
        # held still: the page's heartbeat keeps it held (an answer later than 0.3 s, as a page
        # drawing in software on a loaded machine can be, lapses it for that moment)
        recent = [m["held"] for m in lab.spy.since("cmd/joystick", t_still - 0.6)]
        print(f"\nheld still: {sum(recent)} of {len(recent)} messages held")
        assert sum(recent) >= 0.8 * len(recent), "the stick dropped while held still"
        cdp = pg.context.new_cdp_session(pg)
        cdp.send("Debugger.enable")
        t_freeze = time.monotonic()
        cdp.send("Debugger.pause")        # the page's scripts stop: no drag events, no answers
        t_rel, _ = lab.spy.wait("cmd/joystick", lambda m: not m["held"], t_freeze, 2.0)
        print(f"\nfrozen page: stick released on the bus {1e3 * (t_rel - t_freeze):.0f} ms after the freeze")
        time.sleep(0.5)
        assert not any(m["held"] for m in lab.spy.since("cmd/joystick", t_rel + 0.05))
        cdp.send("Debugger.resume")
        pg.mouse.up()
    finally:
        pg.context.close()


def test_heartbeats_only_while_a_page_is_connected(lab, page):
    """With a page: held-false heartbeats at about 5 Hz; every message carries held."""
    t0 = time.monotonic()
    time.sleep(1.0)
    msgs = lab.spy.since("cmd/joystick", t0)
    assert all(isinstance(m.get("held"), bool) for m in msgs)
    beats = [m for m in msgs if not m["held"]]
    assert 3 <= len(beats) <= 8, len(beats)
