"""State at a glance: the pinned status bar, one KILL that is red only while armed, who armed or
killed last, Take off and Land on the bus, and a second browser following an Apply."""

from __future__ import annotations

import time

from backend.access.rights import lease_key
from backend.bus import keys
from tests.app.conftest import open_console, slider_thumb, wait_until
from tests.app.test_tuning import weight_box


def badges_of(pg) -> list[str]:
    return [b.get_attribute("data-badge") for b in pg.locator(".helilab-status [data-badge]").all()]


def background(loc) -> str:
    return loc.evaluate("e => getComputedStyle(e).backgroundColor")


def test_status_bar_is_pinned_and_says_armed_killed_and_who(lab, page):
    bar = page.locator(".helilab-status").first
    box = bar.bounding_box()
    page.mouse.move(1100, 500)
    page.mouse.wheel(0, 3000)                   # scroll the control panel to its end
    page.wait_for_timeout(500)
    assert bar.is_visible() and bar.bounding_box() == box, "the bar scrolled away with the panel"
    text = bar.inner_text()
    assert all(ord(ch) < 0x2000 for ch in text), f"a glyph that needs an emoji font: {text!r}"
    kill = page.get_by_role("button", name="KILL")
    assert kill.count() == 1, "exactly one kill button"
    page.get_by_role("button", name="Arm", exact=True).click()
    wait_until(lambda: "armed" in badges_of(page), what="the ARMED badge")
    wait_until(lambda: background(page.get_by_role("button", name="KILL")) != background_gray(page),
               what="KILL turning red")
    red = background(page.get_by_role("button", name="KILL"))
    r, g, b = (int(v) for v in red[red.index("(") + 1:red.index(")")].split(",")[:3])
    assert r > 150 and g < 120 and b < 120, red
    page.get_by_role("button", name="KILL").click()
    wait_until(lambda: "killed" in badges_of(page), what="the KILLED badge")
    wait_until(lambda: "killed by browser" in bar.inner_text(), what="who killed")
    # a kill from elsewhere (a client on the bus) is named as such
    page.get_by_role("button", name="Arm", exact=True).click()
    wait_until(lambda: "armed" in badges_of(page), what="armed again")
    lab.client.put(keys.RigKeys("default").kill, {})
    wait_until(lambda: "killed by another console" in bar.inner_text(), what="a kill from elsewhere named")
    wait_until(lambda: "KILL" == page.get_by_role("button", name="KILL").inner_text().strip(),
               what="KILL back to grey")


def background_gray(page) -> str:
    return "rgb(134, 142, 150)"          # the toolkit's grey button


def test_take_off_and_land_put_their_payloads_on_the_bus(lab, page):
    for label, name in (("Take off", "takeoff"), ("Land", "land")):
        t0 = time.monotonic()
        page.get_by_role("button", name=label).click()
        _, msg = lab.spy.wait("cmd/manoeuvre", lambda m: True, t0, 5.0)
        epoch = lab.client.lease["epoch"]                 # under the page's lease, with its key
        assert msg == {"name": name, "epoch": epoch, "lease": lease_key(lab.client.lease_secret, "default", epoch)}


def test_a_second_browser_follows_an_apply(lab, page, browser):
    """Page B's tuning panel shows page A's applied value shortly after A's Apply reply."""
    b = open_console(browser, lab.url)
    changes: list[float] = []
    sub = lab.client.session.declare_subscriber(keys.RigKeys("default").config_changed,
                                                lambda s: changes.append(time.monotonic()))
    try:
        for pg in (page, b):
            pg.get_by_text("Live plots", exact=True).click()      # folded: two pages draw less
            pg.get_by_text("LQR Q, R (Part 3 P2)").click()
        field_b = weight_box(b, "Q edot")
        before = field_b.input_value()
        thumb = slider_thumb(page, "Q edot log10", 0)
        thumb.focus()
        for _ in range(4):
            thumb.press("ArrowLeft")
        page.get_by_text("press").first.wait_for(timeout=30000)    # the draft's hint: a loaded page draws late
        n0 = len(changes)
        page.get_by_role("button", name="Apply").click()
        wait_until(lambda: len(changes) > n0, what="config/changed on the bus")
        t_reply = changes[n0]
        wait_until(lambda: field_b.input_value() != before, timeout=5.0, step=0.01, what="page B following")
        dt = time.monotonic() - t_reply
        print(f"\nsecond browser showed the applied value {1e3 * dt:.0f} ms after the change was announced")
        assert dt < 1.0        # the target is ~0.2 s; 1 s holds on a loaded 2-core machine
        assert field_b.input_value() == weight_box(page, "Q edot").input_value()
    finally:
        sub.undeclare()
        page.get_by_text("LQR Q, R (Part 3 P2)").click()
        page.get_by_text("Live plots", exact=True).click()
        b.context.close()
