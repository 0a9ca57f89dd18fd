"""Plots that read like a scope: they survive folding, draw only the mode's references, show
travel, and pause per browser."""

from __future__ import annotations

import numpy as np

from backend.bus import keys
from tests.app.conftest import open_console, wait_until


def plot_titles(pg) -> list[str]:
    """The latest values written under each plot."""
    return pg.locator(".helilab-latest").all_inner_texts()


def coloured_pixels(pg, title: str) -> int:
    """How many pixels of the plot titled ``title`` are drawn in its measured line's blue."""
    import imageio.v3 as iio

    plot = pg.locator(".uplot", has=pg.locator(".u-title", has_text=title)).first
    plot.scroll_into_view_if_needed()
    rgb = iio.imread(plot.screenshot())[:, :, :3].astype(int)
    return int(((abs(rgb[:, :, 0] - 31) < 40) & (abs(rgb[:, :, 1] - 119) < 40) & (rgb[:, :, 2] > 170)).sum())


def test_plots_survive_folding_and_show_travel(page):
    wait_until(lambda: coloured_pixels(page, "Pitch [rad]") > 30, what="the pitch plot drawn")
    page.get_by_text("Live plots", exact=True).click()
    page.wait_for_timeout(800)
    page.get_by_text("Live plots", exact=True).click()
    wait_until(lambda: coloured_pixels(page, "Pitch [rad]") > 30, timeout=10, what="the plot drawn again")
    assert "Travel [rad]" in page.locator(".u-title").all_inner_texts()


def test_only_the_references_the_mode_uses(page):
    legends = " ".join(page.locator(".u-legend").all_inner_texts())
    assert "p_c" in legends and "ė_c" in legends          # LQR + I follows p_c and ė_c
    assert "e_c" not in legends.replace("ė_c", "") and "λ̇_c" not in legends


def test_pause_is_per_browser(lab, page, browser):
    b = open_console(browser, lab.url)
    try:
        b.get_by_label("Pause (this browser)").check()
        b.wait_for_timeout(500)
        frozen = plot_titles(b)
        lab.client.put(keys.RigKeys("default").arm, {})
        seen = plot_titles(page)
        lab.client.hold(keys.RigKeys("default").joystick, {"x": 0.5, "y": -0.5, "held": True}, 2.0)
        assert plot_titles(page) != seen, "the other browser's plots stopped too"
        assert plot_titles(b) == frozen, "the paused browser's plots moved"
        b.get_by_label("Pause (this browser)").uncheck()
        wait_until(lambda: plot_titles(b) != frozen, what="plots moving again after un-pausing")
    finally:
        lab.client.put(keys.RigKeys("default").kill, {})
        b.context.close()
