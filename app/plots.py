"""Each browser's live plots, read like a scope: measured solid, estimate dashed, reference
dotted, only the references the active mode follows, the latest values under each plot,
and a pause of this browser's own.

The frame thread computes the decimated window once (:func:`plot_data`) and hands it to every
browser's panel, which sends it unless that browser paused.
"""

from __future__ import annotations

import html
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as up

from app.link import C
from backend.control.signals import MODE_REFERENCES


@dataclass(frozen=True)
class Trace:
    """One line: legend label, telemetry column, colour, role (measured, estimate, reference, input)."""

    label: str
    column: str
    colour: str
    role: str


STYLE = {"measured": {"width": 2.0}, "estimate": {"width": 1.5, "dash": (6.0, 4.0)},
         "reference": {"width": 1.5, "dash": (2.0, 3.0)}, "input": {"width": 1.5}}
M, EST, REF = "#1f77b4", "#ff7f0e", "#2ca02c"
PLOTS: tuple[tuple[str, float, tuple[Trace, ...]], ...] = (   # title, smallest y span shown, traces
    ("Pitch [rad]", 0.05, (Trace("p", "y_p", M, "measured"), Trace("p̂", "xhat_p", EST, "estimate"),
                           Trace("p_c", "r_p_c", REF, "reference"))),
    ("Elevation [rad]", 0.05, (Trace("e", "y_e", M, "measured"), Trace("ê", "xhat_e", EST, "estimate"),
                               Trace("e_c", "r_e_c", REF, "reference"))),
    ("Elevation rate [rad/s]", 0.05, (Trace("ė̂", "xhat_edot", EST, "estimate"),
                                      Trace("ė_c", "r_edot_c", REF, "reference"))),
    ("Travel [rad]", 0.1, (Trace("λ", "y_lam", M, "measured"), Trace("λ̂", "xhat_lam", EST, "estimate"))),
    ("Travel rate [rad/s]", 0.05, (Trace("λ̇̂", "xhat_lamdot", EST, "estimate"),
                                   Trace("λ̇_c", "r_lamdot_c", REF, "reference"))),
    ("Motor volts [V]", 0.5, (Trace("V_f", "u_Vf", "#d62728", "input"), Trace("V_b", "u_Vb", "#9467bd", "input"))),
    ("Estimation error y − C x̂ [rad]", 0.01, (Trace("p", "err_p", M, "measured"), Trace("e", "err_e", EST, "measured"),
                                             Trace("λ", "err_lam", REF, "measured"))),
)


def traces_for(mode: str, traces: tuple[Trace, ...]) -> tuple[Trace, ...]:
    """The traces to draw under ``mode``: references the mode does not follow are left out."""
    used = MODE_REFERENCES.get(mode, ())
    return tuple(t for t in traces if t.role != "reference" or t.column[2:] in used)


def column(rows: np.ndarray, name: str) -> np.ndarray:
    """One telemetry column (n,) of a window, or an estimation error ``err_<signal>``."""
    if name.startswith("err_"):
        m = name[4:]
        return rows[:, C["y_" + m]] - rows[:, C["xhat_" + m]]
    return rows[:, C[name]]


def y_range(curves: list[np.ndarray], min_span: float) -> tuple[float, float]:
    """A y range over ``curves`` at least ``min_span`` wide, centred on a flat signal."""
    finite = [c[np.isfinite(c)] for c in curves]
    finite = [c for c in finite if len(c)]
    if not finite:
        return -min_span / 2, min_span / 2
    lo, hi = min(float(c.min()) for c in finite), max(float(c.max()) for c in finite)
    mid, half = (lo + hi) / 2, max((hi - lo) * 0.55, min_span / 2)
    return mid - half, mid + half


def plot_data(rows: np.ndarray, mode: str) -> list[tuple[str, tuple[Trace, ...], tuple[np.ndarray, ...], tuple]]:
    """For each plot: the latest values in words, its traces, the data (t, *curves), y range."""
    out = []
    # float32 (half the bytes; every array of a plot one dtype), seconds before the latest tick
    t = np.ascontiguousarray(rows[:, C["t"]] - rows[-1, C["t"]], dtype=np.float32)
    for title, span, traces in PLOTS:
        shown = traces_for(mode, traces)
        curves = [np.ascontiguousarray(column(rows, tr.column), dtype=np.float32) for tr in shown]
        latest = " · ".join(f"{tr.label} {c[-1]:+.3f}" for tr, c in zip(shown, curves))
        out.append((latest, shown, (t, *curves), y_range(curves, span)))
    return out


class PlotPanel:
    """One browser's plots in its own folder, with its own Pause."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self.folder = gui.add_folder("Live plots", order=0)
        self._shown: dict[int, tuple[Trace, ...]] = {}
        self._window = 20.0
        with self.folder:
            self.paused = gui.add_checkbox("Pause (this browser)", initial_value=False)
            self.window = gui.add_slider("Window [s]", min=5.0, max=60.0, step=1.0, initial_value=20.0)
            empty = np.zeros(1)
            self.handles = []
            self.values = []
            for title, _, traces in PLOTS:
                self.handles.append(gui.add_uplot(
                    data=(empty, *[empty for _ in traces]), series=self._series(traces), title=title,
                    scales=self._scales(20.0), legend=up.Legend(show=True), aspect=2.2))
                self.values.append(gui.add_html('<div class="helilab-latest"></div>'))

    @staticmethod
    def _scales(window: float) -> dict:
        """A fixed time axis, like a scope's: the last ``window`` seconds up to now (0)."""
        return {"x": up.Scale(time=False, auto=False, range=(-float(window), 0.0))}

    @staticmethod
    def _series(traces: tuple[Trace, ...]) -> tuple:
        return (up.Series(label="t − now [s]"),
                *[up.Series(label=tr.label, stroke=tr.colour, **STYLE[tr.role]) for tr in traces])  # type: ignore[arg-type]

    def show(self, data: list) -> None:
        """Send one frame of plots (frame thread), unless this browser paused."""
        if self.paused.value:
            return
        win = float(self.window.value)
        if win != self._window:                   # the window changed (rare): a new time axis
            self._window = win
            for handle in self.handles:
                handle.scales = self._scales(win)
        for i, (handle, (latest, traces, arrays, _)) in enumerate(zip(self.handles, data)):
            if self._shown.get(i) != traces:        # the mode changed: its references (rare)
                self._shown[i] = traces
                handle.series = self._series(traces)
            handle.data = arrays
            self.values[i].content = (f'<div class="helilab-latest" style="font:12px monospace;color:#333">'
                                      f"latest: {html.escape(latest)}</div>")
