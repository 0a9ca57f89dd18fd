"""Each browser's live plots, read like a scope: measured solid and wide, estimate dashed on top,
reference dotted, only the references the active mode follows; every trace's current value in
the legend without a hover and written under its plot; the last step of a followed reference
measured (rise, overshoot, settling), its instants marked on the plot as dots and its metrics
in the legend and in words under the plot (:mod:`app.console.scope_marks`); a pause of this
browser's own.

The frame thread computes the window once (:func:`plot_data`, shared by every browser with the
same window length) and hands it to every browser's :class:`PlotPanel`, which sends it unless
that browser paused. The y axis is a scope's: a fixed range with round ticks at least the
plot's smallest span wide, moved only when the data leaves it or fills less than a third of it
(each move redraws the plot, so it must be rare), its tick labels written here (one label per
tick, minus signs as U+2212). The time axis spans the window up to now (:func:`scope_time`),
so the page recomputes the axes every frame and keeps them through fold and unfold.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as up

from app.console.link import C
from app.console.polemap import nice_step
from app.console.scope_marks import MARKS, legend_css, mark_curves, mark_instants, row_class
from backend.control.metrics import StepMetrics, step_metrics
from backend.control.modes import DEFAULT, MODE

WINDOW_POINTS = 2000    # rows the step metrics read (20 s: every 10 ms)
PLOT_POINTS = 160       # points drawn per trace
MINUS = "\u2212"


@dataclass(frozen=True)
class Trace:
    """One line: legend label, telemetry column, colour, role (measured, estimate, reference, input)."""

    label: str
    column: str
    colour: str
    role: str


@dataclass(frozen=True)
class Plot:
    """One plot: title, unit, smallest y span shown [unit], its traces, and the step it measures
    (the tracked column and its reference column), a change of at least ``min_step`` [unit]."""

    title: str
    unit: str
    min_span: float
    traces: tuple[Trace, ...]
    step: tuple[str, str] | None = None
    min_step: float = 0.02


# the measured line is drawn first and widest: the estimate (dashed, on top) never hides it
STYLE = {"measured": {"width": 3.0}, "estimate": {"width": 1.5, "dash": (6.0, 4.0)},
         "reference": {"width": 1.5, "dash": (2.0, 3.0)}, "input": {"width": 1.5}}
M, EST, REF = "#1f77b4", "#ff7f0e", "#2ca02c"
PLOTS: tuple[Plot, ...] = (
    Plot("Pitch [rad]", "rad", 0.05, (Trace("p", "y_p", M, "measured"), Trace("p̂", "xhat_p", EST, "estimate"),
                                      Trace("p_c", "r_p_c", REF, "reference")), ("y_p", "r_p_c")),
    Plot("Elevation [rad]", "rad", 0.05, (Trace("e", "y_e", M, "measured"), Trace("ê", "xhat_e", EST, "estimate"),
                                          Trace("e_c", "r_e_c", REF, "reference")), ("y_e", "r_e_c")),
    Plot("Elevation rate [rad/s]", "rad/s", 0.05, (Trace("ė̂", "xhat_edot", EST, "estimate"),
                                                   Trace("ė_c", "r_edot_c", REF, "reference")),
         ("xhat_edot", "r_edot_c")),
    Plot("Travel [rad]", "rad", 0.1, (Trace("λ", "y_lam", M, "measured"), Trace("λ̂", "xhat_lam", EST, "estimate"))),
    Plot("Travel rate [rad/s]", "rad/s", 0.05, (Trace("λ̇̂", "xhat_lamdot", EST, "estimate"),
                                                Trace("λ̇_c", "r_lamdot_c", REF, "reference")),
         ("xhat_lamdot", "r_lamdot_c")),
    Plot("Motor volts [V]", "V", 0.5, (Trace("V_f", "u_Vf", "#d62728", "input"),
                                       Trace("V_b", "u_Vb", "#9467bd", "input"))),
    Plot("Estimation error y − C x̂ [mrad]", "mrad", 2.0, (Trace("p", "err_p", M, "measured"),
                                                          Trace("e", "err_e", EST, "measured"),
                                                          Trace("λ", "err_lam", REF, "measured"))),
)


@dataclass(frozen=True)
class PlotFrame:
    """One plot's share of a frame: its traces, whether it carries the step marks, the data
    (t, *curves, *marks) as float32, the traces' y extent (lo, hi) over finite values (None:
    nothing finite), and the HTML under it: the legend's values, the latest values and the
    last step's metrics in words."""

    traces: tuple[Trace, ...]
    marks: bool
    arrays: tuple[np.ndarray, ...]
    extent: tuple[float, float] | None
    html: str


def traces_for(mode: str, traces: tuple[Trace, ...]) -> tuple[Trace, ...]:
    """The traces to draw under ``mode``: references the mode does not follow are left out."""
    used = MODE[mode].references if mode in MODE else ()
    return tuple(t for t in traces if t.role != "reference" or t.column[2:] in used)


def column(rows: np.ndarray, name: str) -> np.ndarray:
    """One telemetry column (n,) of a window, or an estimation error ``err_<signal>`` [mrad]."""
    if name.startswith("err_"):
        m = name[4:]
        return 1e3 * (rows[:, C["y_" + m]] - rows[:, C["xhat_" + m]])
    return rows[:, C[name]]


def fmt(v: float, decimals: int = 3, sign: bool = False) -> str:
    """A number as people read it: a true minus sign, no "−0", NaN and ∞ in words."""
    if not math.isfinite(v):
        return "NaN" if math.isnan(v) else ("+∞" if v > 0 else f"{MINUS}∞")
    s = f"{v:+.{decimals}f}" if abs(v) < 1e9 else f"{v:+.3g}"
    if float(s) == 0:
        s = s.replace("-", "+")
    s = s.replace("-", MINUS)
    return s if sign else s.lstrip("+")


def ticks(lo: float, hi: float, step: float) -> tuple[tuple[float, ...], tuple[str, ...]]:
    """Round ticks every ``step`` over [lo, hi] and their labels, one distinct label each."""
    decimals = max(0, -math.floor(math.log10(step) + 1e-9))
    first = math.ceil(lo / step - 1e-9)
    splits = tuple(round(k * step, decimals + 2) for k in range(first, math.floor(hi / step + 1e-9) + 1))
    return splits, tuple(fmt(v, decimals) for v in splits)


def scope_range(extent: tuple[float, float] | None, min_span: float,
                current: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """The y range (lo, hi) and its tick step for data spanning ``extent``.

    The range keeps ``current`` while the data stays inside it and fills more than a third of
    it; otherwise it is the data's extent widened by 20 %, at least ``min_span``, rounded out
    to whole tick steps (1, 2 or 5 times a power of ten) so the ticks are round numbers.
    """
    lo, hi = extent if extent is not None else (0.0, 0.0)
    need = max((hi - lo) * 1.2, min_span)
    if current is not None:
        c_lo, c_hi = current
        if c_lo <= lo and hi <= c_hi and (c_hi - c_lo) <= 3.0 * need:
            return c_lo, c_hi, nice_step((c_hi - c_lo) * (1 - 1e-9), 4)
    step = nice_step(need, 4)
    mid = (lo + hi) / 2
    a, b = math.floor((mid - need / 2) / step) * step, math.ceil((mid + need / 2) / step) * step
    return a, b, step


def last_step(t: np.ndarray, r: np.ndarray, min_step: float, max_ramp: float = 0.5,
              steady: float = 0.2) -> int | None:
    """Where the last step of the reference ``r`` (n,) over times ``t`` (n,) [s] began, or None.

    A step: ``r`` held within a tenth of ``min_step`` for ``steady`` s, then moved by at least
    ``min_step`` within ``max_ramp`` s (the stick slews, so a stick step is a short ramp) and has
    held its new value since.
    """
    if len(r) < 3 or not np.all(np.isfinite(r)):
        return None
    tol = 0.1 * min_step
    off = np.flatnonzero(np.abs(r - r[-1]) > tol)
    if not off.size:
        return None
    hold = off[-1] + 1                                     # the final hold's first sample
    i0 = max(int(np.searchsorted(t, t[hold] - max_ramp)) - 1, 0)
    if abs(r[-1] - r[i0]) < min_step:
        return None
    s = i0 + int(np.flatnonzero(np.abs(r[i0:] - r[i0]) > tol)[0])
    before = (t >= t[s] - steady) & (t < t[s])
    if t[s] - steady < t[0] or np.any(np.abs(r[before] - r[i0]) > tol):
        return None                                        # no steady level before it
    return s


@dataclass(frozen=True)
class StepSeen:
    """The last step of a reference and how its signal followed it: when it began [s] and from
    which level, its metrics, whether it has settled (and stayed so), each mark's instants [s]."""

    t_step: float
    level: float
    metrics: StepMetrics
    settled: bool
    instants: dict[str, tuple[float, ...]]


def measure_step(t: np.ndarray, y: np.ndarray, r: np.ndarray, plot: Plot, settle_s: float = 1.0) -> StepSeen | None:
    """The last step of ``r`` (n,) over ``t`` (n,) [s] and how ``y`` (n,) followed it (None: no step).

    Rise, overshoot and settling are :func:`backend.control.metrics.step_metrics` (the ones
    ``helilab sim`` prints) over the step's own data; settling counts once the signal has
    stayed in its band for ``settle_s``.
    """
    s = last_step(t, r, plot.min_step)
    if s is None:
        return None
    sel = t >= t[s] - 0.5
    m = step_metrics(t[sel], y[sel], r[sel], float(t[s]))
    settled = math.isfinite(m.settling_time) and float(t[-1] - t[s]) - m.settling_time >= settle_s
    instants = mark_instants(t[sel], y[sel], r[sel], float(t[s]), m)
    if not settled:
        instants["settled"] = ()
    return StepSeen(float(t[s]), float(r[max(s - 1, 0)]), m, settled, instants)


def mark_values(seen: StepSeen | None) -> list[str]:
    """Each mark's legend value, in the order of :data:`MARKS`."""
    if seen is None:
        return ["—"] * len(MARKS)
    m = seen.metrics
    return [f"{m.rise_time:.2f} s" if math.isfinite(m.rise_time) else "not yet",
            f"{m.overshoot:.1f} %" if math.isfinite(m.overshoot) else "—",
            f"{m.settling_time:.2f} s" if seen.settled else "not yet"]


def step_text(t: np.ndarray, y: np.ndarray, r: np.ndarray, plot: Plot, ref_label: str, settle_s: float = 1.0) -> str:
    """The last step of ``r`` and how ``y`` followed it, in words ('' without a step); the
    metrics are :func:`measure_step`'s."""
    return step_words(measure_step(t, y, r, plot, settle_s), plot, ref_label, float(t[-1]), float(r[-1]))


def step_words(seen: StepSeen | None, plot: Plot, ref_label: str, t_now: float, r_now: float) -> str:
    """A step seen at ``t_now`` [s], its reference now at ``r_now``, in words ('' for None)."""
    if seen is None:
        return ""
    rise, over, settling = mark_values(seen)
    return (f"step {html.escape(ref_label)} {fmt(seen.level)} → {fmt(r_now)} {plot.unit} at "
            f"{fmt(seen.t_step - t_now, 1)} s: rise {rise} · overshoot {over} · settling {settling}")


def decimate(rows: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows, evenly spaced, the latest kept."""
    stride = max(1, int(np.ceil(len(rows) / max_points)))
    return rows[::-1][::stride][::-1]


def plot_data(rows: np.ndarray, mode: str) -> list[PlotFrame]:
    """Each plot's frame from a window of telemetry ``rows`` (n, columns) in time order.

    The step metrics read every row given (up to :data:`WINDOW_POINTS`), the curves at most
    :data:`PLOT_POINTS` of them (float32: half the bytes; time in seconds before the latest tick).
    """
    drawn = decimate(rows, PLOT_POINTS)
    t = np.ascontiguousarray(drawn[:, C["t"]] - drawn[-1, C["t"]], dtype=np.float32)
    return [_frame(i, plot, rows, drawn, t, mode) for i, plot in enumerate(PLOTS)]


def _frame(i: int, plot: Plot, rows: np.ndarray, drawn: np.ndarray, t: np.ndarray, mode: str) -> PlotFrame:
    """Plot ``i``'s frame: its curves over the drawn times ``t``, its marks and its text."""
    shown = traces_for(mode, plot.traces)
    curves = [np.ascontiguousarray(column(drawn, tr.column), dtype=np.float32) for tr in shown]
    finite = np.concatenate([c[np.isfinite(c)] for c in curves]) if curves else np.zeros(0)
    extent = (float(finite.min()), float(finite.max())) if finite.size else None
    values = [fmt(float(c[-1]), sign=True) for c in curves]
    latest = " · ".join(f'<span style="color:{tr.colour}">{html.escape(tr.label)} {v}</span>'
                        for tr, v in zip(shown, values))
    body = (f'<div class="helilab-latest" style="font:12px monospace;color:#333;margin:-2px 0 2px 4px">'
            f"latest ({html.escape(plot.unit)}): {latest}</div>")
    ref = next((tr for tr in shown if plot.step and tr.column == plot.step[1]), None)
    marks: list[np.ndarray] = []
    if ref is not None and plot.step is not None:
        full_t, r = rows[:, C["t"]], column(rows, plot.step[1])
        seen = measure_step(full_t, column(rows, plot.step[0]), r, plot)
        instants = {k: tuple(v - float(full_t[-1]) for v in w) for k, w in seen.instants.items()} if seen else {}
        marks = mark_curves(t, np.asarray(column(drawn, plot.step[0]), dtype=np.float32), instants)
        text = step_words(seen, plot, ref.label, float(full_t[-1]), float(r[-1]))
        if text:
            body += (f'<div class="helilab-step" style="font:12px monospace;color:#333;margin:0 0 6px 4px">'
                     f"{text}</div>")
        css = legend_css(i, values, mark_values(seen))
    else:
        css = legend_css(i, values, [])
    return PlotFrame(shown, bool(marks), (t, *curves, *marks), extent, css + body)


def scope_time(arrays: tuple[np.ndarray, ...], window: float, odd: bool) -> tuple[np.ndarray, ...]:
    """A plot's data (t, *curves) spanning the time axis exactly: from ``-window`` (a blank
    sample there if the data begins later) to now, which on ``odd`` frames is a millionth of
    the window later (invisible).

    The page's chart recomputes its axes only when its time scale moves, and a resize in the
    same moment as a data update cancels that recomputation (uPlot's redraw after setData drops
    the pending one): a chart unfolded or first laid out while data streams in keeps the axes
    it computed at zero size, i.e. none. The time scale follows the data's span, so moving its
    end by a hair every other frame has the page recompute the axes on every frame.
    """
    t, *curves = arrays
    if len(t) and t[0] > -window:
        t = np.concatenate([np.array([-window], dtype=t.dtype), t])
        curves = [np.concatenate([np.array([np.nan], dtype=c.dtype), c]) for c in curves]
    t = np.array(t, dtype=np.float64)
    if len(t):
        t[-1] = 1e-6 * window if odd else 0.0
    return (t, *curves)


class PlotPanel:
    """One browser's plots in its own folder, with its own Pause, window and y ranges."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.folder = gui.add_folder("Live plots", order=0)
        self._shown: dict[int, tuple[tuple[Trace, ...], bool]] = {}
        self._ranges: dict[int, tuple[float, float]] = {}
        self._window = 20.0
        self._frames = 0
        with self.folder:
            self.paused = gui.add_checkbox("Pause (this browser)", initial_value=False)
            self.window = gui.add_slider("Window [s]", min=5.0, max=60.0, step=1.0, initial_value=20.0)
            self.handles = []
            self.values = []
            for i, plot in enumerate(PLOTS):
                lo, hi, step = scope_range(None, plot.min_span)
                self._ranges[i] = (lo, hi)
                # drawn from the start as the default mode's first frame will: no rebuild on it
                shown = traces_for(DEFAULT, plot.traces)
                marks = plot.step is not None and any(tr.column == plot.step[1] for tr in shown)
                self._shown[i] = (shown, marks)
                series = self._series(i, shown, marks)
                self.handles.append(gui.add_uplot(
                    data=(np.array([-20.0, 0.0]), *[np.full(2, np.nan) for _ in series[1:]]), series=series,
                    title=plot.title, scales=self._scales(20.0, lo, hi), axes=self._axes(20.0, lo, hi, step),
                    legend=up.Legend(show=True), aspect=2.2, padding=(10, 24, 0, 0)))   # the top tick whole
                self.values.append(gui.add_html('<div class="helilab-latest"></div>'))

    @staticmethod
    def _scales(window: float, lo: float, hi: float) -> dict:
        """A scope's axes: time as its data spans it (:func:`scope_time`: the last ``window``
        seconds up to now), and a fixed y range."""
        return {"x": up.Scale(time=False), "y": up.Scale(auto=False, range=(float(lo), float(hi)))}

    @staticmethod
    def _axes(window: float, lo: float, hi: float, step: float) -> tuple:
        xs, xl = ticks(-float(window), 0.0, nice_step(float(window), 4))
        ys, yl = ticks(lo, hi, step)
        width = min(90, 18 + 7 * max(len(v) for v in yl))       # wide enough for "−0.025"
        return (up.Axis(splits=xs, values=xl), up.Axis(splits=ys, values=yl, size=width))

    @staticmethod
    def _series(i: int, traces: tuple[Trace, ...], marks: bool) -> tuple:
        """Plot ``i``'s series: time, its traces, then (``marks``) the step's marks as points only;
        each legend row with its own class (:func:`~app.console.scope_marks.row_class`)."""
        lines = [up.Series(label=tr.label, stroke=tr.colour, **STYLE[tr.role]) for tr in traces]  # type: ignore[arg-type]
        dots = [up.Series(label=mk.label, stroke="rgba(0,0,0,0)", width=1.0,
                          points=up.Series_Points(show=True, size=mk.size, width=2.0, stroke=mk.colour, fill=mk.colour))
                for mk in MARKS] if marks else []
        return tuple({**sr, "class": row_class(i, j)} for j, sr in enumerate([up.Series(label="t − now [s]"), *lines, *dots]))

    def show(self, frames: list[PlotFrame]) -> None:
        """Send one frame of plots (frame thread), unless this browser paused."""
        if self.paused.value:
            return
        win = float(self.window.value)
        rescale = win != self._window              # the window changed (rare): new time axes
        self._window = win
        for i, (handle, plot, frame) in enumerate(zip(self.handles, PLOTS, frames)):
            if self._shown.get(i) != (frame.traces, frame.marks):   # the mode changed: its references (rare)
                self._shown[i] = (frame.traces, frame.marks)
                handle.series = self._series(i, frame.traces, frame.marks)
            lo, hi, step = scope_range(frame.extent, plot.min_span, self._ranges.get(i))
            if rescale or (lo, hi) != self._ranges.get(i):
                self._ranges[i] = (lo, hi)
                handle.scales = self._scales(win, lo, hi)
                handle.axes = self._axes(win, lo, hi, step)
            handle.data = scope_time(frame.arrays, win, self._frames % 2 == 1)
            self.values[i].content = frame.html
        self._frames += 1
