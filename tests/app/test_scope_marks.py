"""What the plots write besides their curves, without a browser: the step's marks at the instants
its metrics name, the legend's values as a style sheet, and the time axis the page recomputes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.console.plots import PLOTS, PlotPanel, measure_step, plot_data, scope_time
from app.console.scope_marks import MARKS, css_text, legend_css, mark_curves, mark_instants, row_class
from backend.control.metrics import step_metrics
from tests.app.test_plot_axes import rows_of

RATE = next(i for i, p in enumerate(PLOTS) if p.title.startswith("Elevation rate"))


def second_order(t_step: float, size: float, zeta: float = 0.3, wn: float = 6.0, n: int = 1500, dt: float = 0.01):
    """A reference step of ``size`` at ``t_step`` and an underdamped response to it."""
    t = np.arange(n) * dt
    r = np.where(t >= t_step, size, 0.0)
    tau = np.clip(t - t_step, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    y = size * (1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta * wn / wd * np.sin(wd * tau)))
    return t, np.where(t >= t_step, y, 0.0), r


def test_the_marks_sit_where_the_metrics_say():
    t, y, r = second_order(5.0, 0.15)
    m = step_metrics(t, y, r, 5.0)
    at = mark_instants(t, y, r, 5.0, m)
    t10, t90 = at["rise"]
    assert t90 - t10 == pytest.approx(m.rise_time, abs=1e-9)
    assert np.interp(t10, t, y) == pytest.approx(0.1 * 0.15, abs=0.01 * 0.15 + 0.15 * 6 * 0.01)
    (peak,) = at["peak"]
    assert peak == t[np.argmax(y)] and m.overshoot > 10          # underdamped: a real overshoot
    assert at["settled"] == (pytest.approx(5.0 + m.settling_time),)


def test_no_overshoot_and_no_settling_leave_their_marks_out():
    t = np.arange(800) * 0.01
    r = np.where(t >= 2.0, 0.2, 0.0)
    y = np.where(t >= 2.0, 0.2 * (1 - np.exp(-(t - 2.0) / 5.0)), 0.0)     # slow: neither 90 % nor settled
    m = step_metrics(t, y, r, 2.0)
    at = mark_instants(t, y, r, 2.0, m)
    assert math.isnan(m.rise_time) and m.overshoot == 0
    assert at["rise"] == () and at["peak"] == (), at


def test_a_mark_curve_is_blank_but_at_its_instants_on_the_line():
    t = np.linspace(-20, 0, 161)
    y = np.sin(t)
    curves = mark_curves(t, y, {"rise": (-5.01, -4.0), "peak": (-30.0,), "settled": ()})
    assert len(curves) == len(MARKS)
    rise, peak, settled = curves
    shown = np.flatnonzero(np.isfinite(rise))
    assert list(t[shown]) == [-5.0, -4.0] and np.allclose(rise[shown], y[shown], atol=1e-6)
    assert not np.isfinite(peak).any() and not np.isfinite(settled).any()   # outside the window: none


def test_the_legend_sheet_writes_each_value_off_the_plot_and_each_mark_always():
    css = legend_css(3, ["+0.012", f"{chr(0x2212)}0.500"], ["0.42 s", "12.3 %", 'not "yet"'])
    off = ".uplot:not(:has(.u-over:hover)) "
    assert f'{off}tr.{row_class(3, 0)} .u-value::after{{content:"0"' in css            # time: now
    assert f'{off}tr.{row_class(3, 1)} .u-value::after{{content:"+0.012"' in css
    assert f'{off}tr.{row_class(3, 2)} .u-value::after{{content:"\u22120.500"' in css
    assert f'.uplot tr.{row_class(3, 3)} .u-value::after{{content:"0.42 s"' in css       # a mark: always
    assert f"{off}tr.{row_class(3, 3)}" not in css
    assert css_text('not "yet"') in css and '"not "yet""' not in css
    assert css.startswith("<style>") and css.endswith("</style>") and "</style>" not in css[:-8]


def test_css_text_cannot_close_its_string_or_its_sheet():
    s = css_text('a"b\\c\nd')
    assert s == '"a\\"b\\\\c d"'


def test_the_time_axis_spans_the_window_and_its_end_moves_every_other_frame():
    t = np.linspace(-12.0, 0.0, 50, dtype=np.float32)
    y = np.ones(50, dtype=np.float32)
    even = scope_time((t, y), 20.0, False)
    odd = scope_time((t, y), 20.0, True)
    assert even[0][0] == -20.0 and math.isnan(even[1][0]) and len(even[0]) == len(even[1]) == 51
    assert even[0][-1] == 0.0 and 0.0 < odd[0][-1] <= 1e-4            # invisible on a 20 s axis
    assert np.array_equal(even[1], odd[1], equal_nan=True) and np.array_equal(even[0][:-1], odd[0][:-1])
    full = np.linspace(-20.0, 0.0, 50)
    assert len(scope_time((full, full), 20.0, False)[0]) == 50            # already spans it: no padding


def test_a_frame_carries_the_step_marks_and_their_metrics_in_the_legend():
    t, y, r = second_order(6.0, 0.15, n=1500)
    frames = plot_data(rows_of(1500, xhat_edot=y, r_edot_c=r), "lqr")
    rate = frames[RATE]
    assert rate.marks and len(rate.arrays) == len(PlotPanel._series(RATE, rate.traces, True))
    seen = measure_step(t, y, r, PLOTS[RATE])
    assert seen is not None
    drawn_t = rate.arrays[0]
    rise, peak, settled = rate.arrays[-3:]
    assert np.isfinite(rise).sum() == 2 and np.isfinite(peak).sum() == 1 and np.isfinite(settled).sum() == 1
    t10 = seen.instants["rise"][0] - t[-1]
    assert abs(float(drawn_t[np.flatnonzero(np.isfinite(rise))[0]]) - t10) <= 20 * 0.01 / 2 + 1e-6   # nearest drawn sample
    m = seen.metrics
    assert f'content:"{m.rise_time:.2f} s"' in rate.html and f'content:"{m.overshoot:.1f} %"' in rate.html
    assert f'content:"{m.settling_time:.2f} s"' in rate.html
    assert f"rise {m.rise_time:.2f} s" in rate.html                     # the same in words beside it
    flat = [f for i, f in enumerate(frames) if i != RATE and f.marks]
    assert all(not np.isfinite(a).any() for f in flat for a in f.arrays[-3:])   # no step there: no marks
