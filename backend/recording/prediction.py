"""The model flown from the measured state with the recorded volts, for a look at a fit.

Each window of the flying segments starts at the measured angles and the lab's filtered rates
and integrates eq. (8) (:func:`plant.model.accelerations`, with the coefficients given and the
motors' lag) for ``horizon`` seconds, semi-implicit Euler at the loop period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from backend.recording.flight import Flight
from backend.recording.regression import SETTLE_S, LabFilter
from plant.model import Coefficients, accelerations, unmix
from plant.signals import VB, VF, Y_E, Y_LAM, Y_P

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Windows of ``horizon`` s flown by a model from the measured state with the recorded volts:
    ``t`` (m,) [s], ``measured`` and ``predicted`` (m, 3) for p [rad], e [rad] and lamdot [rad/s]
    (the lab's filtered rate), a NaN row between windows; ``rms`` (3,) of the difference."""

    t: Array
    measured: Array
    predicted: Array
    rms: tuple[float, float, float]


PREDICTED = ("p", "e", "lamdot")


def predict(flight: Flight, segments: list[tuple[int, int]], c: Coefficients, tau: float,
            horizon: float = 1.0, v_max: float = math.inf) -> Prediction:
    """Fly the model (``c``, motor lag ``tau`` [s]) for ``horizon`` s from the measured state at the
    start of each window of the flying segments (rates from the lab's filter), with the recorded volts."""
    dt, filt = flight.dt, LabFilter(flight.dt)
    L = max(int(round(horizon / dt)), 2)
    u = np.clip(np.where(np.isfinite(flight.u), flight.u, 0.0), -v_max, v_max)
    alpha = math.exp(-dt / tau) if tau > 0 else 0.0
    m = np.empty_like(u)                           # the motors' volts at each tick
    m[0] = u[0]
    m[1:] = lfilter([1 - alpha], [1.0, -alpha], u[:-1], axis=0, zi=alpha * u[:1])[0]
    mean = u + (m - u) * ((tau / dt) * (1 - alpha) if tau > 0 else 0.0)   # their mean over each period
    vs_all, vd_all = unmix(mean[:, VF], mean[:, VB])
    starts, rates = [], np.zeros_like(flight.y)
    settle = int(round(SETTLE_S / dt))
    for s0, s1 in segments:
        rates[s0:s1] = filt.rate(flight.y[s0:s1])
        starts += list(range(s0 + settle, s1 - L, L))
    if not starts:
        nan = float("nan")
        return Prediction(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), (nan, nan, nan))
    k0 = np.array(starts)
    p, e = flight.y[k0, Y_P].copy(), flight.y[k0, Y_E].copy()
    pd, ed, ld = rates[k0, Y_P].copy(), rates[k0, Y_E].copy(), rates[k0, Y_LAM].copy()
    pred = np.full((len(k0), L + 1, 3), np.nan)
    pred[:, 0] = np.column_stack([p, e, ld])
    for j in range(L - 1):
        idx = k0 + j
        pdd, edd, ldd = accelerations(p, pd, e, ed, ld, vs_all[idx], vd_all[idx], c, cos=np.cos, sin=np.sin)
        pd, ed, ld = pd + dt * pdd, ed + dt * edd, ld + dt * ldd
        p, e = p + dt * pd, e + dt * ed
        pred[:, j + 1] = np.column_stack([p, e, ld])
    idx = k0[:, None] + np.arange(L + 1)[None, :]
    meas = np.stack([flight.y[idx, Y_P], flight.y[idx, Y_E], rates[idx, Y_LAM]], axis=-1)
    meas[:, L] = np.nan                             # the separator row
    t = flight.t[idx].astype(float)
    t[:, L] = np.nan
    diff = (pred - meas)[:, :L]
    rms = tuple(float(np.sqrt(np.mean(diff[..., i] ** 2))) for i in range(3))
    return Prediction(t.ravel(), meas.reshape(-1, 3), pred.reshape(-1, 3), rms)  # type: ignore[arg-type]
