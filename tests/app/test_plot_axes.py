"""The plots' numbers without a browser: the scope's y range and ticks, the step the console finds
and the metrics it writes (the ones ``helilab sim`` prints), the frame built from telemetry rows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.console.link import COLS, C
from app.console.plots import MINUS, PLOTS, PlotPanel, fmt, last_step, plot_data, scope_range, step_text, ticks
from backend.control.metrics import step_metrics

PITCH = PLOTS[0]


@pytest.mark.parametrize("level", [0.0, -0.515, 0.3, 100.0, -3.0])
@pytest.mark.parametrize("noise", [0.0, 1e-6, 1e-3])
@pytest.mark.parametrize("min_span", [0.01, 0.05, 2.0])
def test_a_flat_or_noisy_signal_gets_the_floor_span_around_it(level, noise, min_span):
    y = level + noise * np.random.default_rng(1).standard_normal(200)
    lo, hi, step = scope_range((float(y.min()), float(y.max())), min_span)
    assert lo <= y.min() and y.max() <= hi
    assert min_span * (1 - 1e-9) <= hi - lo <= 3 * max(min_span, 1.2 * (y.max() - y.min())), (lo, hi)   # no noise-sized axis
    splits, labels = ticks(lo, hi, step)
    assert 2 <= len(splits) <= 11
    assert len(set(labels)) == len(labels), labels


def test_no_data_is_a_floor_span_about_zero():
    lo, hi, _ = scope_range(None, 0.05)
    assert lo < 0 < hi and 0.05 <= hi - lo <= 0.15


@pytest.mark.parametrize("current,extent,keeps", [
    ((-0.1, 0.1), (-0.05, 0.04), True),      # inside, fills most of it
    ((-0.1, 0.1), (0.0, 0.15), False),       # left it above
    ((-0.1, 0.1), (-0.3, 0.0), False),       # left it below
    ((-1.0, 1.0), (0.0, 0.01), False),       # fills a tiny part of it: zoom in
    ((-0.04, 0.04), (0.0, 0.0), True),       # flat, at the floor
])
def test_the_range_moves_only_when_the_data_leaves_it_or_is_lost_in_it(current, extent, keeps):
    lo, hi, _ = scope_range(extent, 0.05, current)
    assert ((lo, hi) == current) == keeps
    assert lo <= extent[0] and extent[1] <= hi


def test_a_fresh_range_is_kept_on_the_next_frame():
    """No flapping: whatever range a frame picks, the same data keeps it."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        a = float(rng.uniform(-5, 5))
        extent = (a, a + float(rng.exponential(0.3)))
        lo, hi, _ = scope_range(extent, 0.05)
        assert scope_range(extent, 0.05, (lo, hi))[:2] == (lo, hi)


@pytest.mark.parametrize("lo,hi,step", [(-0.04, 0.04, 0.02), (-1.0, 0.5, 0.5), (-20.0, 0.0, 5.0),
                                        (-0.002, 0.001, 0.0005), (-60.0, 0.0, 20.0)])
def test_tick_labels_are_distinct_round_and_signed_with_a_true_minus(lo, hi, step):
    splits, labels = ticks(lo, hi, step)
    assert len(set(labels)) == len(labels)
    for v, s in zip(splits, labels):
        assert (s.startswith(MINUS)) == (v < 0), (v, s)
        assert "-" not in s and float(s.replace(MINUS, "-")) == pytest.approx(v)
    assert splits[0] >= lo - 1e-12 and splits[-1] <= hi + 1e-12


@pytest.mark.parametrize("v,text", [(-0.0, "0.000"), (-0.0004, "0.000"), (0.25, "0.250"), (-1.5, f"{MINUS}1.500"),
                                    (float("nan"), "NaN"), (float("inf"), "+∞")])
def test_numbers_read_as_people_write_them(v, text):
    assert fmt(v) == text


def first_order(t_step: float, size: float, tau: float, ramp: float = 0.0, n: int = 2000, dt: float = 0.01,
                level: float = 0.0):
    """A reference step (or ramp of ``ramp`` s) and a first-order response to it, sampled every ``dt``."""
    t = np.arange(n) * dt
    r = level + size * np.clip((t - t_step) / ramp, 0, 1) if ramp else level + size * (t >= t_step)
    y = np.empty(n)
    y[0] = level
    for i in range(1, n):
        y[i] = y[i - 1] + dt / tau * (r[i - 1] - y[i - 1])
    return t, y, r


@pytest.mark.parametrize("size,ramp,level", [(0.2, 0.0, 0.0), (-0.15, 0.0, 0.05), (0.3, 0.2, -0.1), (0.05, 0.4, 0.0)])
def test_a_step_or_a_short_ramp_is_found_where_it_began(size, ramp, level):
    t, _, r = first_order(8.0, size, 0.3, ramp, level=level)
    s = last_step(t, r, 0.02)
    assert s is not None and t[s] == pytest.approx(8.0, abs=0.011 + ramp / 10)   # a ramp: once past tolerance


@pytest.mark.parametrize("case", ["flat", "small", "slow ramp", "no level before", "still moving"])
def test_what_is_not_a_step_is_not_measured(case):
    t = np.arange(2000) * 0.01
    r = {"flat": np.full(2000, 0.1), "small": 0.01 * (t >= 5), "slow ramp": np.clip((t - 5) / 3, 0, 1) * 0.3,
         "no level before": 0.2 * (t >= 0.05), "still moving": 0.02 * t}[case]
    assert last_step(t, r, 0.02) is None


def test_the_console_writes_the_metrics_the_simulator_prints():
    t, y, r = first_order(5.0, 0.2, 0.4)
    text = step_text(t, y, r, PITCH, "p_c")
    sel = t >= 4.5
    m = step_metrics(t[sel], y[sel], r[sel], 5.0)
    assert f"rise {m.rise_time:.2f} s" in text and f"overshoot {m.overshoot:.1f} %" in text
    assert f"settling {m.settling_time:.2f} s" in text
    assert m.rise_time == pytest.approx(0.4 * math.log(9), rel=0.05)       # first order: tau ln 9
    assert f"0.000 → 0.200 rad at {MINUS}15.0 s" in text


def test_settling_waits_until_the_signal_has_stayed_settled():
    t, y, r = first_order(17.0, 0.2, 0.4)         # 3 s of data after the step: not settled for 1 s yet
    t, y, r = t[:1850], y[:1850], r[:1850]
    text = step_text(t, y, r, PITCH, "p_c")
    m = step_metrics(t[t >= 16.5], y[t >= 16.5], r[t >= 16.5], 17.0)
    assert math.isfinite(m.settling_time) and m.settling_time > 0.5     # it has settled, only just
    assert "settling not yet" in text and f"rise {m.rise_time:.2f} s" in text


def rows_of(n: int, **cols: np.ndarray) -> np.ndarray:
    rows = np.zeros((n, len(COLS)))
    rows[:, C["t"]] = np.arange(n) * 0.01
    for name, v in cols.items():
        rows[:, C[name]] = v
    return rows


def test_a_frame_has_every_plot_its_latest_values_and_only_the_modes_references():
    n = 1500
    rows = rows_of(n, y_e=-0.515, xhat_e=-0.515, r_e_c=0.4, y_p=np.linspace(0, 0.1, n))
    frames = plot_data(rows, "lqr_i")
    # one array per series the page is given: time, the traces, the marks of a followed step
    assert [len(f.arrays) for f in frames] == [len(PlotPanel._series(i, f.traces, f.marks)) for i, f in enumerate(frames)]
    assert [f.marks for f in frames] == [p.step is not None and any(tr.column == p.step[1] for tr in f.traces)
                                         for p, f in zip(PLOTS, frames)]
    assert all(len(a) <= 160 for f in frames for a in f.arrays)
    elev = frames[1]
    assert [tr.label for tr in elev.traces] == ["e", "ê"]           # e_c: not followed under LQR + I
    assert f"e {MINUS}0.515" in elev.html and "ê" in elev.html and "e_c" not in elev.html
    assert frames[0].extent == pytest.approx((0.0, 0.1), abs=1e-6)
    assert "p +0.100" in frames[0].html
    assert "helilab-step" not in frames[0].html                      # a ramp, not a step


def test_a_step_in_the_telemetry_is_written_under_its_plot():
    t, y, r = first_order(6.0, 0.15, 0.3, n=1500)
    frames = plot_data(rows_of(1500, xhat_edot=y, r_edot_c=r), "lqr")
    rate = next(f for f, p in zip(frames, PLOTS) if p.title.startswith("Elevation rate"))
    assert "helilab-step" in rate.html and "step ė_c 0.000 → 0.150 rad/s" in rate.html
    assert all("helilab-step" not in f.html for f in frames if f is not rate)


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e30])
def test_hostile_telemetry_values_keep_the_frame_finite(bad):
    rows = rows_of(300, y_p=0.01)
    rows[150:160, C["y_p"]] = bad
    frames = plot_data(rows, "lqr")
    lo, hi, step = scope_range(frames[0].extent, PITCH.min_span)
    assert all(math.isfinite(v) for v in (lo, hi, step)) and hi > lo
    assert len(set(ticks(lo, hi, step)[1])) == len(ticks(lo, hi, step)[1])
