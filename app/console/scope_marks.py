"""What a scope writes on its plots besides the curves: the instants of a step's metrics as
marks, and every legend entry's current value shown without a hover.

The marks are extra series of a plot, NaN but at the samples nearest the rise's 10 % and 90 %
crossings, the overshoot's peak and the settling instant, each at the followed signal's value
there, so they sit on its line. Their instants follow :func:`backend.control.metrics.step_metrics`
(the metrics ``helilab sim`` prints): the same pre-step level, the rise's 90 % crossing its 10 %
crossing plus the rise time, settling the step's instant plus the settling time.

uPlot's legend writes a value only under the cursor ("--" otherwise), and a value callback
cannot travel to the page; so each legend row carries a class of its own and a style sheet sent
with the plot's text writes the current value in the row's value cell whenever the cursor is not
over the plot (a mark's row always shows its metric).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.control.metrics import StepMetrics

LEGEND_FONT = "14px"       # uPlot's legend text


@dataclass(frozen=True)
class Mark:
    """One kind of mark: legend label, colour, and its point's diameter [px]."""

    label: str
    colour: str
    size: float


MARKS: tuple[Mark, ...] = (Mark("rise", "#e377c2", 9.0), Mark("peak", "#d62728", 11.0),
                           Mark("settled", "#8c564b", 11.0))


def mark_instants(t: np.ndarray, y: np.ndarray, r: np.ndarray, t_step: float,
                  m: StepMetrics) -> dict[str, tuple[float, ...]]:
    """When each mark sits [s] for ``y`` (n,) following ``r`` (n,) over ``t`` (n,), stepping at
    ``t_step``, with ``m`` its :func:`~backend.control.metrics.step_metrics`.

    ``rise``: the 10 % and 90 % crossings of the normalised response (none before the 90 % one);
    ``peak``: its largest value (only with an overshoot); ``settled``: the settling instant
    (none while not settled).
    """
    out: dict[str, tuple[float, ...]] = {mk.label: () for mk in MARKS}
    after, before = t >= t_step, (t < t_step) & (t >= t_step - 0.1)
    if not np.any(after):
        return out
    y0 = float(np.mean(y[before])) if np.any(t < t_step) else float(y[0])
    step = float(r[after][-1]) - y0
    if step == 0:
        return out
    ta, s = t[after], (y[after] - y0) / step
    c10, c90 = np.flatnonzero(s >= 0.1), np.flatnonzero(s >= 0.9)
    if c10.size and c90.size:
        out["rise"] = (float(ta[c10[0]]), float(ta[c90[0]]))
    if math.isfinite(m.overshoot) and m.overshoot > 0:
        out["peak"] = (float(ta[int(np.argmax(s))]),)
    if math.isfinite(m.settling_time):
        out["settled"] = (t_step + m.settling_time,)
    return out


def mark_curves(t: np.ndarray, y: np.ndarray, instants: dict[str, tuple[float, ...]]) -> list[np.ndarray]:
    """One curve per :data:`MARKS` over the drawn times ``t`` (n,): NaN but at the samples
    nearest its instants (those inside the window), where it is the drawn signal ``y`` (n,)."""
    out = []
    for mk in MARKS:
        c = np.full(len(t), np.nan, dtype=np.float32)
        for when in instants.get(mk.label, ()):
            if len(t) and t[0] <= when <= t[-1]:
                i = int(np.argmin(np.abs(t - when)))
                c[i] = y[i]
        out.append(c)
    return out


def css_text(s: str) -> str:
    """``s`` as a CSS string literal."""
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def legend_css(plot: int, values: list[str], marks: list[str]) -> str:
    """The style sheet that writes plot ``plot``'s legend values while the cursor is off the
    plot: now (0 s) for its time, ``values`` for its traces (series 1..); then ``marks`` for
    its marks, always."""
    rules = []
    for j, v in enumerate(["0", *values, *marks]):
        row = f"tr.{row_class(plot, j)}"
        off = ".uplot:not(:has(.u-over:hover)) " if j <= len(values) else ".uplot "
        rules.append(f"{off}{row} .u-value{{font-size:0}}"
                     f"{off}{row} .u-value::after{{content:{css_text(v)};font-size:{LEGEND_FONT}}}")
        if j > len(values):                            # a mark's swatch: its dot
            rules.append(f"{row} .u-marker{{border:2px solid {MARKS[j - len(values) - 1].colour}!important;border-radius:50%}}")
    return "<style>" + "".join(rules) + "</style>"


def row_class(plot: int, series: int) -> str:
    """The class of plot ``plot``'s legend row of series ``series`` (0: time, 1: its first trace)."""
    return f"helilab-p{plot}-s{series}"
