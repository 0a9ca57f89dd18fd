r"""The identification's regression: accelerations and regressors from a flight, both from the lab's filter.

Eq. (8) with the simulator's friction and imbalance (:func:`plant.model.accelerations`) is
linear in the per-rig coefficients of :class:`plant.model.Coefficients`,

.. math::

    \ddot p = a_p V_d - b_p \dot p + c_p \cos p, \qquad
    \ddot e = a_{eg} \cos e + a_{es} V_s \cos p - b_e \dot e, \qquad
    \ddot\lambda = a_\lambda V_s \cos e \sin p - b_\lambda \dot\lambda,

so each column of the regression is the model evaluated with one coefficient set to 1 and
the others 0 (:func:`regressor`): nothing here retypes the equations. The accelerations are the
lab's filtered derivative ``D = wc (1 - q^-1) / (1 - a q^-1)`` (:class:`FilteredDerivative`,
50 s/(s + 50) at the loop rate) applied twice to the measured angles. Since
``D = F Δ/dt`` with the low-pass ``F = wc dt / (1 - a q^-1)``, twice applied it is exactly
``F²`` of the second difference, which is the acceleration at the previous tick:

.. math::

    D^2 y_k = F^2 \left[ \frac{y_k - 2 y_{k-1} + y_{k-2}}{\Delta t^2} \right]
            = F^2 \left[ \phi(x_{k-1}, v_{k-1}) \right] \theta + F^2[\varepsilon],

and every regressor goes through the same ``F²`` (``F = D`` of the running integral), so the
filter's lag and its gain (1.05 at 500 Hz) cancel. In the regressors the rates are centred at
that tick, ``(y_{k+1} - y_{k-1}) / (2 Δt)`` (``F`` of it is the lab's rate averaged over two
ticks). The volts are the motors' effective volts through a first-order lag ``τ`` (the
simulator's motor model, exact for held volts), averaged over the two periods with the second
difference's triangular weight.

The controller feeds the measurement noise back into the volts, so the regressors of a tick are
correlated with its accelerations' noise and a direct least squares is biased (K2 by 6-10 % at
the encoders' resolution). The fit is therefore two-stage least squares per equation with
instruments ``Z``: the lag-free regressors :data:`IV_DELAYS_S` earlier, beyond the filtered
noise's memory. ``τ`` is profiled on the criterion :math:`\sum_i e_i^T P_{Z_i} e_i / s_i`
(first with the accelerations' spread as ``s_i``, then with the residuals').

Only ticks where the rig flies count (:func:`flying_segments`): finite, consecutive, more than
:data:`FLY_MARGIN` from the table, the top and the pitch stops, each segment's first
:data:`SETTLE_S` (and the instruments' delay) dropped. Rows are grouped in blocks of
:data:`BLOCK_S` for the covariance (:mod:`backend.recording.identify`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from backend.control.estimators import FilteredDerivative
from backend.recording.flight import Flight, IdentifyError
from plant.model import Coefficients, accelerations, unmix
from plant.params import HeliParams
from plant.signals import VB, VF, Y_E, Y_LAM, Y_P

Array = NDArray[np.float64]
FLY_MARGIN = math.radians(2.0)   # rad from the table, the top stop and the pitch stops
SETTLE_S = 0.3                   # s dropped at each segment's start: the filters settle (15 / wc)
MIN_SEGMENT_S = 0.5              # s a segment must fly beyond its settling
BLOCK_S = 2.0                    # s per block of the covariance
IV_DELAYS_S = (0.15, 0.2, 0.3)   # s, how much earlier the instruments are taken
COEFS = tuple(f.name for f in dataclasses.fields(Coefficients))
ANGLE_NAMES = ("p", "e", "lam")


class LabFilter:
    """The lab's filtered derivative (:class:`FilteredDerivative`, its ``wc`` and ``a``) along time.

    ``rate(x)`` is exactly what ``FilteredDerivative.step`` returns tick by tick for a signal
    starting at ``x[0]`` (a test checks it); ``lowpass(x)`` is its ``F``: the rate of the
    running integral.
    """

    def __init__(self, dt: float) -> None:
        lab = FilteredDerivative(dt)
        self.dt, self.wc, self.a = dt, lab.wc, lab.a

    def rate(self, x: Array) -> Array:
        """(n, ...) -> (n, ...) [unit/s], as the lab's estimator with its state started at ``x[0]``."""
        x = np.asarray(x, dtype=float)
        return lfilter([self.wc, -self.wc], [1.0, -self.a], x - x[0], axis=0)

    def lowpass(self, x: Array) -> Array:
        """``F x``, shape kept: the lab's rate of ``dt * cumsum(x)``."""
        return self.rate(np.cumsum(x, axis=0) * self.dt)


def _structure() -> dict[str, int]:
    """Which equation (0 pitch, 1 elevation, 2 travel) each coefficient enters, from the model,
    checked to be linear in the coefficients (least squares needs it)."""
    rng = np.random.default_rng(0)
    probe = [rng.uniform(-0.5, 0.5, 16) for _ in range(5)] + [rng.uniform(0, 8, 16), rng.uniform(-4, 4, 16)]
    cols = {n: np.array(regressor(probe, n)) for n in COEFS}
    c = rng.uniform(-1, 1, len(COEFS))
    whole = np.array(accelerations(*probe, Coefficients(*c), cos=np.cos, sin=np.sin))
    if not np.allclose(whole, sum(ci * cols[n] for ci, n in zip(c, COEFS)), atol=1e-12):
        raise RuntimeError("plant.model.accelerations is no longer linear in its coefficients")
    out = {}
    for n, col in cols.items():
        rows = [i for i in range(3) if np.any(col[i] != 0)]
        if len(rows) != 1:
            raise RuntimeError(f"coefficient {n} enters {len(rows)} equations; one expected")
        out[n] = rows[0]
    return out


def regressor(inputs: list[Array], name: str) -> tuple[Array, Array, Array]:
    """The model's accelerations with coefficient ``name`` = 1 and the others 0 [rad/s² per unit].

    ``inputs`` = (p, pdot, e, edot, lamdot, Vs, Vd), arrays of one shape.
    """
    unit = Coefficients(**{n: float(n == name) for n in COEFS})
    acc = accelerations(*inputs, unit, cos=np.cos, sin=np.sin)
    return tuple(np.broadcast_to(a, np.shape(inputs[0])) for a in acc)   # type: ignore[return-value]


EQUATION = _structure()
EQUATIONS = tuple(tuple(n for n in COEFS if EQUATION[n] == i) for i in range(3))


def _volt_coefficients() -> tuple[str, ...]:
    """The coefficients whose regressor holds the volts (the model evaluated at other volts differs)."""
    rng = np.random.default_rng(1)
    base = [rng.uniform(-0.5, 0.5, 8) for _ in range(5)]
    one, other = base + [np.full(8, 6.0), np.full(8, 1.0)], base + [np.full(8, 3.0), np.full(8, -2.0)]
    return tuple(n for n in COEFS if not np.allclose(regressor(one, n), regressor(other, n)))


VOLT_COEFS = _volt_coefficients()


def effective_volts(u: Array, dt: float, tau: float) -> Array:
    """The motors' volts through the lag ``tau`` [s], triangle-averaged over the two periods
    around each tick (the second difference's weight), shape (n, 2) [V]."""
    if tau <= 0.0:
        m_prev = np.vstack([u[:1], u[:-1]])
        return 0.5 * (m_prev + u)
    r = dt / tau
    alpha = math.exp(-r)
    m = np.empty_like(u)
    m[0] = u[0]
    m[1:] = lfilter([1 - alpha], [1.0, -alpha], u[:-1], axis=0, zi=alpha * u[:1])[0]
    w1 = (-math.expm1(-r) - r * alpha) / r**2           # tau^2 (1 - e^-r (1 + r)) / dt^2
    w2 = -math.expm1(-r) / r - w1
    u_prev, m_prev = np.vstack([u[:1], u[:-1]]), np.vstack([m[:1], m[:-1]])
    return 0.5 * (u_prev + u) + (m_prev - u_prev) * w1 + (m - u) * w2


def flying_segments(flight: Flight, rig: HeliParams) -> list[tuple[int, int]]:
    """[start, stop) tick ranges where the rig flies, each at least SETTLE_S + MIN_SEGMENT_S long."""
    y, u = flight.y, flight.u
    ok = np.isfinite(y).all(axis=1) & np.isfinite(u).all(axis=1)
    e, p = y[:, Y_E], y[:, Y_P] - rig.p_off
    fly = ok & (e > rig.e_min + FLY_MARGIN) & (e < rig.e_max - FLY_MARGIN) & (np.abs(p) < rig.pitch_limit - FLY_MARGIN)
    step = np.diff(flight.seq) == 1
    cont = np.concatenate([[False], step & fly[1:] & fly[:-1]])   # tick k continues the segment of k-1
    starts = np.flatnonzero(fly & ~cont)
    need = int(round((SETTLE_S + MIN_SEGMENT_S) / flight.dt))
    out = []
    for s in starts:
        stop = s + 1
        while stop < len(fly) and cont[stop]:
            stop += 1
        if stop - s >= need:
            out.append((int(s), int(stop)))
    return out


def _segment_columns(flight: Flight, s0: int, s1: int, v: Array, filt: LabFilter,
                     names: tuple[str, ...] = COEFS, with_acc: bool = True) -> tuple[Array, dict[str, Array]]:
    """Accelerations (n, 3) [rad/s²] and the filtered regressor of each coefficient in ``names``
    (n,) over one segment, with the effective volts ``v`` (ticks, 2) [V] of the whole flight."""
    y = flight.y[s0:s1]
    acc = filt.rate(filt.rate(y)) if with_acc else np.zeros(0)
    rates = np.gradient(y, flight.dt, axis=0)
    vs, vd = unmix(v[s0:s1, VF], v[s0:s1, VB])
    inputs = [y[:, Y_P], rates[:, Y_P], y[:, Y_E], rates[:, Y_E], rates[:, Y_LAM], vs, vd]
    phi = np.column_stack([regressor(inputs, n)[EQUATION[n]] for n in names])
    phi = np.vstack([phi[:1], phi[:-1]])                           # phi at the previous tick
    cols = filt.lowpass(filt.lowpass(phi))
    return acc, {n: cols[:, j] for j, n in enumerate(names)}


@dataclass
class Regression:
    """Per equation i over the rows used: accelerations ``a[i]`` (N,), regressors ``X[i]``
    (N, p_i), the instruments' orthonormal basis ``Q[i]`` (N, q_i) and the instruments ``Z[i]``;
    ``block`` (N,) the covariance's block of each row."""

    a: list[Array]
    X: list[Array]
    Q: list[Array]
    Z: list[Array]
    block: NDArray[np.int64]
    block_segment: NDArray[np.int64]      # (B,) the segment each block lies in


class FlightData:
    """A flight's flying segments, prepared once: accelerations, instruments, blocks.

    Instruments are the regressors without lag, :data:`IV_DELAYS_S` earlier: the volts respond
    to the measurement noise through the controller, so the regressors of the same ticks are
    correlated with the accelerations' noise (a direct least squares would be biased); the
    filtered noise of a row is uncorrelated with anything :data:`IV_DELAYS_S` before it. Only
    the regressors holding volts change with the lag; the others are computed once.
    """

    def __init__(self, flight: Flight, rig: HeliParams, segments: list[tuple[int, int]], filt: LabFilter) -> None:
        dt = flight.dt
        self.flight, self.filt, self.segments = flight, filt, segments
        self.u = np.clip(np.where(np.isfinite(flight.u), flight.u, 0.0), -rig.v_max, rig.v_max)
        delays = [int(round(d / dt)) for d in IV_DELAYS_S]
        first = int(round(SETTLE_S / dt)) + max(delays)
        per_block = int(round(BLOCK_S / dt))
        v0 = effective_volts(self.u, dt, 0.0)
        self.rows: list[NDArray[np.int64]] = []
        self.fixed: list[dict[str, Array]] = []
        self.block_segment: list[int] = []
        acc_all: list[list[Array]] = [[], [], []]
        Z_all: list[list[Array]] = [[], [], []]
        blocks, nb = [], 0
        for s0, s1 in segments:
            rows = np.arange(first, s1 - s0) if s1 - s0 > first else np.arange(0)
            acc, cols = _segment_columns(flight, s0, s1, v0, filt) if len(rows) else (None, {})
            self.rows.append(rows)
            self.fixed.append({n: c[rows] for n, c in cols.items() if n not in VOLT_COEFS})
            if not len(rows):
                continue
            for i, names in enumerate(EQUATIONS):
                acc_all[i].append(acc[rows, i])
                Z_all[i].append(np.column_stack([cols[n][rows - d] for d in delays for n in names]))
            ids = np.arange(len(rows)) // per_block
            last = ids[-1]
            if last > 0 and (len(rows) - last * per_block) < per_block // 2:
                ids[ids == last] = last - 1                            # a short tail joins its block
            blocks.append(ids + nb)
            nb += int(ids.max()) + 1
            self.block_segment += [len(self.rows) - 1] * (int(ids.max()) + 1)
        self.block = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
        if not blocks:
            return
        self.a = [np.concatenate(x) for x in acc_all]
        self.Z = [np.vstack(z) for z in Z_all]
        self.Q = [np.linalg.qr(scaled(z)[0])[0] for z in self.Z]

    @property
    def seconds(self) -> float:
        return len(self.block) * self.flight.dt

    @property
    def blocks(self) -> int:
        return int(self.block.max()) + 1 if len(self.block) else 0

    def regression(self, tau: float) -> Regression:
        """The regression with motor lag ``tau`` [s] in the volts."""
        v = effective_volts(self.u, self.flight.dt, tau)
        X_all: list[list[Array]] = [[], [], []]
        for (s0, s1), rows, fixed in zip(self.segments, self.rows, self.fixed):
            if len(rows):
                cols = dict(fixed)
                cols.update({n: c[rows] for n, c in
                             _segment_columns(self.flight, s0, s1, v, self.filt, VOLT_COEFS, False)[1].items()})
                for i, names in enumerate(EQUATIONS):
                    X_all[i].append(np.column_stack([cols[n] for n in names]))
        return Regression(self.a, [np.vstack(x) for x in X_all], self.Q, self.Z, self.block,
                          np.array(self.block_segment, dtype=np.int64))


def scaled(M: Array) -> tuple[Array, Array]:
    """Columns divided by their RMS (zero columns kept), and the RMS."""
    scale = np.sqrt((M**2).mean(axis=0))
    scale[scale == 0] = 1.0
    return M / scale, scale


def iv_fit(reg: Regression) -> tuple[list[Array], list[float], list[float]]:
    """Per equation, two-stage least squares: coefficients, residual sums of squares and the
    residuals' part the instruments explain, e_i' P_Z e_i (what the lag is profiled on)."""
    thetas, rss, proj = [], [], []
    for i, (X, Q, a) in enumerate(zip(reg.X, reg.Q, reg.a)):
        Xs, xs = scaled(X)
        fitted = Q @ (Q.T @ Xs)                                          # first stage
        sv = np.linalg.svd(Q.T @ Xs, compute_uv=False)
        if not len(sv) or sv[-1] < 1e-6 * sv[0]:
            raise IdentifyError(f"the flight does not excite the {ANGLE_NAMES[i]} equation's terms "
                                f"{', '.join(EQUATIONS[i])} apart: fly steps of pitch, travel and elevation")
        th = np.linalg.lstsq(fitted, a, rcond=None)[0] / xs
        e = a - X @ th
        r = float(e @ e)
        thetas.append(th)
        rss.append(r)
        qe = Q.T @ e
        proj.append(float(qe @ qe))
    return thetas, rss, proj
