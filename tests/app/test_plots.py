"""Plots that read like a scope, as a person sees them in Chromium: they survive folding, a reload
and a console restart, draw only the mode's references and the travel angle, keep a flat signal
on a sensible axis with clean ticks, show every trace's latest value without a hover, keep the
measured line visible under the estimate, measure a reference step, and pause per browser."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from playwright.sync_api import Error as PlaywrightError

from app.console.plots import MINUS, PLOTS
from app.console.scope_marks import MARKS
from backend.bus import keys
from backend.control.metrics import step_metrics
from backend.control.signals import R_EDOTC
from plant.signals import EDOT
from tests.app.conftest import PHONE, open_console, serving, wait_until
from tests.labproc import free_port, helilab, stop

K = keys.RigKeys("default")
# every live plot's chart as the page holds it: title, y range, tick values and labels, axis size
CHARTS_JS = """() => Object.values(window.__viserTestpoints?.uplots || {}).map(({chart: u}) => {
  const ctx = document.createElement("canvas").getContext("2d");
  const y = u.axes[1];
  ctx.font = y.font[0];
  return {title: u.root.querySelector(".u-title")?.innerText, lo: u.scales.y.min, hi: u.scales.y.max,
          splits: y._splits, labels: y._values, xlabels: u.axes[0]._values, size: y._size,
          widest: Math.max(...(y._values || []).map(v => ctx.measureText(v).width)),
          legend: [...u.root.querySelectorAll(".u-legend .u-label")].map(e => e.innerText),
          // each legend row's value as it shows: the page's own text, or what the plot's sheet writes over it
          shown: [...u.root.querySelectorAll(".u-legend .u-value")].map(e => {
            const after = getComputedStyle(e, "::after").content;
            return getComputedStyle(e).fontSize === "0px" && after && after !== "none" ? JSON.parse(after) : e.innerText;
          }),
          found: [u.axes[0]._found, y._found],   // the last three curves: a plot's marks, where it has them
          marks: u.data.slice(-3).map(c => [...c].filter(Number.isFinite).length),
          // the line of latest values written under this chart: the first one after it in the page
          latest: [...document.querySelectorAll(".helilab-latest")]
                  .find(e => u.root.compareDocumentPosition(e) & Node.DOCUMENT_POSITION_FOLLOWING)?.innerText,
          step: [...document.querySelectorAll(".helilab-step")]
                .find(e => u.root.compareDocumentPosition(e) & Node.DOCUMENT_POSITION_FOLLOWING)?.innerText};
})"""
MARK_LABELS = {mk.label for mk in MARKS}


def latest_lines(pg) -> list[str]:
    """The latest values written under each plot."""
    return pg.locator(".helilab-latest").all_inner_texts()


def charts(pg) -> dict[str, dict]:
    return {c["title"]: c for c in pg.evaluate(CHARTS_JS) if c["title"] in {p.title for p in PLOTS}}


def pixels(pg, title: str, rgb_want: tuple[int, int, int], tol: int = 40) -> int:
    """How many pixels of the plot titled ``title`` are drawn in (about) ``rgb_want``."""
    import imageio.v3 as iio

    shot = plot_shot(pg, title)
    if shot is None:
        return 0
    rgb = iio.imread(shot)[:, :, :3].astype(int)
    return int(np.all(np.abs(rgb - np.array(rgb_want)) < tol, axis=2).sum())


SWAPPED = ("not attached", "not visible", "not an HTMLElement")   # playwright's, on an element swapped under it


def plot_shot(pg, title: str, tries: int = 5) -> bytes | None:
    """A screenshot of the plot titled ``title``, looked up again if the page replaced the plot
    while it was taken (a new y range rebuilds a chart; a page still building its panel after a
    reload replaces it); None if it was replaced every time."""
    plot = pg.locator(".uplot", has=pg.locator(".u-title", has_text=title)).first
    for _ in range(tries):
        try:
            plot.scroll_into_view_if_needed()
            return plot.screenshot()
        except PlaywrightError as exc:
            if not any(m in str(exc) for m in SWAPPED):
                raise
            time.sleep(0.1)
    return None


def hue_columns(pg, title: str) -> tuple[np.ndarray, np.ndarray]:
    """Which pixel columns of the plot titled ``title`` (its chart, above the legend) hold a bluish
    (measured) and an orange (estimate) pixel: two (width,) bool arrays. By hue rather than exact
    colour: a thin dashed line over another is drawn in blends of the two."""
    import imageio.v3 as iio

    plot = pg.locator(".uplot", has=pg.locator(".u-title", has_text=title)).first
    plot.scroll_into_view_if_needed()
    rgb = iio.imread(plot.screenshot())[:, :, :3].astype(int)
    r, _, b = np.moveaxis(rgb[: int(0.75 * rgb.shape[0])], 2, 0)     # the legend's swatches sit below
    return np.any(b - r > 50, axis=0), np.any((r - b > 80) & (r > 150), axis=0)


BLUE, ORANGE = (31, 119, 180), (255, 127, 14)
RISE = tuple(int(MARKS[0].colour[i:i + 2], 16) for i in (1, 3, 5))


def test_plots_survive_folding_and_show_travel(page):
    wait_until(lambda: pixels(page, "Pitch [rad]", BLUE) > 30, what="the pitch plot drawn")
    page.get_by_text("Live plots", exact=True).click()
    page.wait_for_timeout(800)
    page.get_by_text("Live plots", exact=True).click()
    wait_until(lambda: pixels(page, "Pitch [rad]", BLUE) > 30, timeout=10, what="the plot drawn again")
    assert "Travel [rad]" in page.locator(".u-title").all_inner_texts()


def test_the_measured_line_shows_beside_the_estimate(page):
    """Filtered derivative: p̂ is p, so the two lines coincide; the wide measured line still shows."""
    wait_until(lambda: pixels(page, "Pitch [rad]", BLUE) > 30, what="the pitch plot drawn")
    # the columns the two lines run through: the window fills as the console hears the rig
    wait_until(lambda: np.sum(np.logical_or(*hue_columns(page, "Pitch [rad]"))) > 150, 40, "the lines drawn across")
    blue, orange = hue_columns(page, "Pitch [rad]")
    line = blue | orange
    assert orange.sum() > 0.15 * line.sum(), ("no estimate drawn", orange.sum(), line.sum())
    # the dashed estimate lies on the measured line: the measured one shows in its gaps and beside it
    assert blue.sum() > 0.6 * line.sum() and blue.sum() > orange.sum(), (blue.sum(), orange.sum(), line.sum())


def test_only_the_references_the_mode_uses(page):
    legends = " ".join(page.locator(".u-legend").all_inner_texts())
    assert "p_c" in legends and "ė_c" in legends          # LQR + I follows p_c and ė_c
    assert "e_c" not in legends.replace("ė_c", "") and "λ̇_c" not in legends


def test_a_flat_signal_has_a_sensible_axis_and_clean_ticks(page):
    """On the table everything is flat (the estimation error is exactly 0): no 0..100 axis and no
    axis zoomed onto noise; every tick label distinct, the negative ones with their minus sign
    and wide enough to be read whole."""
    page.mouse.move(640, 150)
    wait_until(lambda: pixels(page, "Pitch [rad]", BLUE) > 30, what="telemetry plotted")   # not the empty axis

    def drawn() -> bool:              # each chart made and its axis drawn (labels set), looked at in turn
        for plot in PLOTS:
            page.locator(".uplot", has=page.locator(".u-title", has_text=plot.title)).first.scroll_into_view_if_needed()
        seen = charts(page)
        return len(seen) == len(PLOTS) and all(c["labels"] and c["xlabels"] for c in seen.values())

    wait_until(drawn, timeout=30, what="every plot's chart drawn", step=0.5)
    seen = charts(page)
    for plot in PLOTS:
        c = seen[plot.title]
        span = c["hi"] - c["lo"]
        assert plot.min_span * 0.999 <= span, (plot.title, c["lo"], c["hi"])
        labels, splits = c["labels"], c["splits"]
        assert len(labels) >= 2 and len(set(labels)) == len(labels), (plot.title, labels)
        for v, s in zip(splits, labels):
            assert s.startswith(MINUS) == (v < -1e-12), (plot.title, v, s)
        assert c["widest"] + 10 <= c["size"], f"{plot.title}: labels {labels} wider than the axis ({c['size']} px)"
        assert len(set(c["xlabels"])) == len(c["xlabels"]) and c["xlabels"][0].startswith(MINUS)
    err = seen["Estimation error y − C x̂ [mrad]"]
    assert err["lo"] < 0 < err["hi"] and err["hi"] - err["lo"] <= 3 * PLOTS[-1].min_span


def test_every_traces_latest_value_shows_without_a_hover(page):
    """Off the plots, every legend row reads its trace's latest value (no "--"), the value
    written under the plot; the time row reads now (0)."""
    page.mouse.move(640, 150)                       # nowhere near a plot
    page.wait_for_timeout(500)
    seen = charts(page)
    lines = latest_lines(page)
    assert len(lines) == len(PLOTS)
    for plot, line in zip(PLOTS, lines):
        for label in seen[plot.title]["legend"][1:]:            # every trace of the legend (not t)
            if label not in MARK_LABELS:
                assert f"{label} +" in line or f"{label} {MINUS}" in line, (plot.title, label, line)
    for plot in PLOTS:
        c = seen[plot.title]
        assert c["shown"][0] == "0", (plot.title, c["shown"])
        rows = [(lab, v) for lab, v in zip(c["legend"][1:], c["shown"][1:]) if lab not in MARK_LABELS]
        assert rows and all(v != "--" and v[:1] in "+" + MINUS for _, v in rows), (plot.title, rows)
        # the legend and the line under the plot come from the same frame: the same numbers
        assert c["latest"] and all(f"{lab} {v}" in c["latest"] for lab, v in rows), (plot.title, rows, c["latest"])


def test_the_axes_come_back_after_folding_and_unfolding(page):
    """Fold the plots while telemetry streams in, unfold: every plot has its tick labels again,
    the y ones as before and the x ones the window's (the Elevation plot once came back bare)."""
    wait_until(lambda: pixels(page, "Pitch [rad]", BLUE) > 30, what="the pitch plot drawn")

    def labelled() -> dict[str, tuple]:
        seen = charts(page)
        return {t: (tuple(c["labels"] or ()), tuple(c["xlabels"] or ())) for t, c in seen.items()
                if c["labels"] and c["xlabels"] and c["found"][1][1] > 0}

    wait_until(lambda: len(labelled()) == len(PLOTS), timeout=20, what="every plot's ticks before folding")
    before = labelled()
    folder = page.get_by_text("Live plots", exact=True)
    for pause in (300, 1500, 3000):                  # streamed frames while folded: none to many
        folder.click()
        page.wait_for_timeout(pause)
        folder.click()
        wait_until(lambda: len(labelled()) == len(PLOTS), timeout=10, what=f"every plot's ticks after a {pause} ms fold")
        after = labelled()
        for title, (ys, xs) in after.items():
            assert len(ys) >= 2 and xs == before[title][1], (title, ys, xs)
        assert after["Elevation [rad]"][0] == before["Elevation [rad]"][0]      # on the table: the same range
    page.wait_for_timeout(1000)                      # and they stay
    assert len(labelled()) == len(PLOTS)


def test_the_cursor_reads_the_values_where_it_points(page):
    plot = page.locator(".uplot", has=page.locator(".u-title", has_text="Pitch [rad]")).first
    plot.scroll_into_view_if_needed()
    over = plot.locator(".u-over").bounding_box()
    page.mouse.move(over["x"] + 0.9 * over["width"], over["y"] + over["height"] / 2)
    values = plot.locator(".u-legend .u-value")

    def traces() -> list[str]:                      # time and the traces: not the marks (their metric)
        return values.all_inner_texts()[:4]

    wait_until(lambda: "--" not in traces(), timeout=5, what="values in the legend under the cursor")
    t, *ys = (float(v.replace(MINUS, "-").replace(",", "")) for v in traces())
    assert t == pytest.approx(-2.0, abs=1.5) and len(ys) == 3      # 9/10 of the way along 20 s
    # under the cursor the page's own values show, not the latest ones written over them off the plot
    sizes = plot.locator(".u-legend .u-value").evaluate_all("es => es.slice(0, 4).map(e => getComputedStyle(e).fontSize)")
    assert "0px" not in sizes, sizes
    page.mouse.move(640, 150)


def test_a_reference_step_is_measured_under_its_plot(lab, page):
    """An elevation-rate step from the bus (as a scripted experiment sends it): the plot writes
    its rise, overshoot and settling; the rise agrees with the metrics of the full-rate telemetry."""
    lab.client.put(K.arm, {})
    done = threading.Event()
    flying = threading.Thread(target=_repeat, args=(lambda: lab.client.put(K.reference, {"edot_c": 0.15}), done),
                              daemon=True)
    t0 = time.monotonic()
    flying.start()
    step = page.locator(".helilab-step", has_text="ė_c")
    try:
        wait_until(lambda: step.count() and "rise 0." in step.first.inner_text(), timeout=8,
                   what="the step's rise under the elevation-rate plot")
        text = step.first.inner_text()
        tel = [(tm.t, tm.xhat[EDOT], tm.r[R_EDOTC]) for t, tm in list(lab.client.telemetry) if t > t0 - 2]
        rate = charts(page)["Elevation rate [rad/s]"]
        rise_px = _steady(lambda: pixels(page, "Elevation rate [rad/s]", RISE))
    finally:
        done.set()
        flying.join(2)
        lab.client.put(K.kill, {})
    assert "step ė_c" in text and "→ 0.150 rad/s" in text and "overshoot" in text, text
    t, y, r = (np.array(v) for v in zip(*tel))
    t_step = t[np.flatnonzero(r > 0.1)[0]]
    m = step_metrics(t, y, r, t_step)
    shown = float(text.split("rise ", 1)[1].split(" s", 1)[0])
    assert shown == pytest.approx(m.rise_time, abs=0.1), (text, m)
    # the step's marks on the plot: the rise's two crossings as dots, the rise in its legend row
    assert rate["marks"][0] == 2, rate["marks"]
    legend = dict(zip(rate["legend"], rate["shown"]))
    # read at once with the words beside the plot (a later frame may measure the rise a sample apart)
    assert legend["rise"] == rate["step"].split("rise ", 1)[1].split(" · ", 1)[0], (legend, rate["step"])
    assert legend["peak"].endswith(" %") or legend["peak"] == "—", legend
    assert rise_px > 20, "no rise mark drawn"


def _steady(look, tries: int = 5) -> int:
    """``look()``, again if the chart it looked at was rebuilt under it (a new y range rebuilds it)."""
    for _ in range(tries - 1):
        try:
            return look()
        except Exception as e:                      # noqa: BLE001: playwright's, on an element swapped under it
            if not any(m in str(e) for m in SWAPPED):
                raise
            time.sleep(0.1)
    return look()


def _repeat(put, done: threading.Event, period: float = 0.02) -> None:
    while not done.is_set():
        put()
        time.sleep(period)


def test_pause_is_per_browser(lab, page, browser):
    b = open_console(browser, lab.url)
    try:
        b.get_by_label("Pause (this browser)").check()
        b.wait_for_timeout(500)
        frozen = latest_lines(b)
        lab.client.put(K.arm, {})
        seen = latest_lines(page)
        lab.client.hold(K.joystick, {"x": 0.5, "y": -0.5, "held": True}, 2.0)
        assert latest_lines(page) != seen, "the other browser's plots stopped too"
        assert latest_lines(b) == frozen, "the paused browser's plots moved"
        b.get_by_label("Pause (this browser)").uncheck()
        wait_until(lambda: latest_lines(b) != frozen, what="plots moving again after un-pausing")
    finally:
        lab.client.put(K.kill, {})
        b.context.close()


def test_plots_come_back_after_a_reload(lab, browser):
    pg = open_console(browser, lab.url)
    try:
        wait_until(lambda: pixels(pg, "Pitch [rad]", BLUE) > 30, what="the pitch plot drawn")
        pg.reload()
        pg.locator(".helilab-status").first.wait_for(timeout=60000)   # a loaded machine builds the panel slowly
        wait_until(lambda: pixels(pg, "Pitch [rad]", BLUE) > 30, timeout=20, what="the plot drawn after the reload")
        assert len(latest_lines(pg)) == len(PLOTS)
    finally:
        pg.context.close()


def test_plots_come_back_after_the_console_restarts(lab, browser):
    """The page's websocket drops (the console process restarts on the same port): the page
    reconnects by itself and draws its plots again."""
    port = free_port()
    args = ("ui", "--rig", "default", "--connect", lab.endpoint, "--lab-config", str(lab.lab_config), "--sign-in",
            "--port", str(port))
    ui = helilab(*args)
    pg = None
    try:
        wait_until(lambda: serving(port), timeout=60, what="the console serving")
        pg = open_console(browser, f"http://127.0.0.1:{port}", session_of=lab.url)
        wait_until(lambda: pixels(pg, "Pitch [rad]", BLUE) > 30, what="the pitch plot drawn")
        stop(ui, timeout=15)
        pg.wait_for_timeout(1500)
        # mark what the page drew before: the rig may sit still, so the values alone need not change
        pg.evaluate("() => document.querySelectorAll('.helilab-latest').forEach(e => e.dataset.old = '1')")
        ui = helilab(*args)
        wait_until(lambda: serving(port), timeout=60, what="the restarted console serving")
        fresh = pg.locator(".helilab-latest:not([data-old])", has_text="latest")
        wait_until(lambda: fresh.count() == len(PLOTS), timeout=40, what="the plots built again after the reconnect")
        wait_until(lambda: pixels(pg, "Pitch [rad]", BLUE) > 30, timeout=20, what="the plot drawn after the reconnect")
    finally:
        if pg is not None:
            pg.context.close()
        text = stop(ui, timeout=15)
    assert "Traceback" not in text, text[-2000:]


def test_plots_on_a_phone(lab, browser):
    """On the 390x844 touch page the plots sit in the bottom sheet: drawn, with their values."""
    pg = open_console(browser, lab.url, **PHONE)
    try:
        title = pg.locator(".u-title", has_text="Pitch [rad]").first
        title.scroll_into_view_if_needed()
        wait_until(lambda: pixels(pg, "Pitch [rad]", BLUE) > 20, timeout=20, what="the pitch plot on the phone")
        line = pg.locator(".helilab-latest").first
        line.scroll_into_view_if_needed()
        box = line.bounding_box()
        assert box and 0 <= box["x"] and box["x"] + box["width"] <= 390 + 1, box
        assert "p +" in line.inner_text() or f"p {MINUS}" in line.inner_text()
    finally:
        pg.context.close()
