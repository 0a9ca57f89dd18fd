"""Step-response metrics of a logged signal (pure numpy).

One function for every reader of a step: ``helilab sim`` prints them for a scenario's tracked
signals, and the console writes them under the plot of a signal whose reference stepped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class StepMetrics:
    """Rise time 10-90 % [s], overshoot [% of the step], 2 % settling time [s] after the step,
    steady-state error [signal unit] (reference minus the mean of the last 10 % of the run)."""

    rise_time: float
    overshoot: float
    settling_time: float
    steady_state_error: float


def step_metrics(t: NDArray, y: NDArray, r: NDArray, t_step: float, band: float = 0.02) -> StepMetrics:
    r"""Metrics of ``y`` following the step of ``r`` at ``t_step``.

    Parameters
    ----------
    t, y, r : array, shape (n,)
        Time [s], the signal and its reference (same unit), in time order.
    t_step : float
        When the reference stepped [s].
    band : float
        Settling band, a fraction of the final deviation.

    Returns
    -------
    StepMetrics
        With the normalised response :math:`s(t)` and its final value :math:`s_f` (the mean of
        the last 10 % of ``s``):

        .. math::

            s(t) = \frac{y(t) - y_0}{r_1 - y_0}, \qquad
            t_r = t_{s \ge 0.9} - t_{s \ge 0.1}, \qquad
            M_p = 100\,\max(0, \max_t s(t) - 1), \qquad
            t_s = \min\{\tau : |s(t) - s_f| \le \mathrm{band}\,|s_f|\ \forall t > \tau\}

        where :math:`y_0` is the mean of ``y`` over the 0.1 s before the step and :math:`r_1`
        the reference's last value; NaN where a quantity is not reached (no step: all NaN but
        the steady-state error).
    """
    t, y, r = (np.asarray(a, dtype=float) for a in (t, y, r))
    after = t >= t_step
    y0 = float(np.mean(y[(t < t_step) & (t >= t_step - 0.1)])) if np.any(t < t_step) else float(y[0])
    r1 = float(r[after][-1])
    step = r1 - y0
    tail = y[int(len(y) * 0.9):]
    sse = r1 - float(np.mean(tail))
    if step == 0:
        return StepMetrics(float("nan"), float("nan"), float("nan"), sse)
    ta, s = t[after] - t_step, (y[after] - y0) / step
    def first(mask: NDArray) -> float:
        idx = np.flatnonzero(mask)
        return float(ta[idx[0]]) if idx.size else float("nan")
    rise = first(s >= 0.9) - first(s >= 0.1)
    overshoot = max(0.0, float(np.max(s)) - 1.0) * 100.0
    final = float(np.mean(s[int(len(s) * 0.9):]))
    outside = np.flatnonzero(np.abs(s - final) > band * max(abs(final), 1e-12))
    settling = float(ta[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(ta) else (
        0.0 if not outside.size else float("nan"))
    return StepMetrics(rise, overshoot, settling, sse)
