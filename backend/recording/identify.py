r"""The model checked against a recorded flight: its coefficients, the motors' lag, honest intervals.

The regression (accelerations from the lab's filtered derivative, regressors from eq. (8) itself,
instruments against the noise the controller feeds back) is :mod:`backend.recording.regression`.
Here the motors' lag ``τ`` is profiled, each equation fitted by two-stage least squares, and the
parameters reported with their intervals.

Residuals of a filtered regression are coloured, so the covariance of
``β = (θ_p, θ_e, θ_λ, τ)`` is the cluster-robust GMM sandwich over blocks of :data:`BLOCK_S`
(long beside the residuals' correlation), with the profiled ``τ`` by its Jacobian column; the
intervals use the t quantile with (blocks - 1) degrees of freedom and the delta method for the
derived parameters (K3, V_s*, torques):

.. math::

    \hat\Sigma = (G^T W G)^{-1} G^T W S W G (G^T W G)^{-1}, \quad
    G = \operatorname{diag}_i(Z_i^T J_i), \quad W = \operatorname{diag}_i\left((\sigma_i^2 Z_i^T Z_i)^{-1}\right), \quad
    S = \frac{B}{B - 1} \sum_b \left(m_b m_b^T + m_b m_{b+1}^T + m_{b+1} m_b^T\right),

with :math:`m_b` the block's moments :math:`(Z_{i,b}^T e_{i,b})_i` (the cross terms for adjacent
blocks of one segment: the accelerations are second differences, whose edge terms the next block
cancels) and :math:`J_i` the residuals' Jacobian in ``β``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.stats import t as student_t

from backend.recording.flight import Flight, IdentifyError
from backend.recording.regression import (BLOCK_S, EQUATIONS, MIN_SEGMENT_S, SETTLE_S, FlightData, LabFilter,
                                          Regression, flying_segments, iv_fit)
from plant.model import Coefficients
from plant.params import HeliParams

Array = NDArray[np.float64]
MIN_BLOCKS = 10                  # blocks a fit needs (20 s of flight)
TAU_MAX = 0.2                    # s, longest motor lag searched
LEVEL = 0.95
CROSS_WEIGHT = 1.0               # adjacent blocks' cross products: their edge terms cancel in full


@dataclass(frozen=True)
class Parameter:
    """A reported parameter: its value from fitted coefficients, the lag [s] and the rig's
    inertias (the rig file's own value is the same function of the file's coefficients)."""

    name: str
    label: str
    unit: str
    of: Callable[[Coefficients, float, HeliParams], float]

    def of_rig(self, rig: HeliParams) -> float:
        """What the lab's model (8) says for a rig file: no lag, friction or imbalance."""
        return self.of(Coefficients.from_params(rig), 0.0, rig) + 0.0     # + 0.0: no -0


def _vs_star(c: Coefficients) -> float:
    return -c.a_eg / c.a_es          # the hover sum: a_eg + a_es V_s* = 0 at p = e = 0


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("K1", "K1", "rad/s² per V", lambda c, tau, r: c.a_p),
    Parameter("K2", "K2", "rad/s² per V", lambda c, tau, r: c.a_es),
    Parameter("K3", "K3", "1/s²", lambda c, tau, r: c.a_lam * _vs_star(c)),
    Parameter("v_s_star", "V_s*", "V", lambda c, tau, r: _vs_star(c)),
    Parameter("pitch_imbalance", "pitch imbalance (front heavy +)", "N m", lambda c, tau, r: -c.bias_p * r.j_p),
    Parameter("friction_pitch", "pitch friction", "N m s/rad", lambda c, tau, r: c.b_p * r.j_p),
    Parameter("friction_elevation", "elevation friction", "N m s/rad", lambda c, tau, r: c.b_e * r.j_e),
    Parameter("friction_travel", "travel friction", "N m s/rad", lambda c, tau, r: c.b_lam * r.j_lam),
    Parameter("motor_lag", "motor lag", "s", lambda c, tau, r: tau),
)


@dataclass(frozen=True)
class Estimate:
    """One parameter: estimate, standard error and 95 % interval [low, high], and the values of
    the rig file and of Table 1 (with the report's V_s*)."""

    name: str
    label: str
    unit: str
    value: float
    stderr: float
    low: float
    high: float
    rig_file: float
    table1: float

    def covers(self, v: float) -> bool:
        return bool(self.low <= v <= self.high)


@dataclass(frozen=True)
class Identification:
    """The fit: estimates, fitted coefficients and lag [s], and what it was fitted on."""

    estimates: tuple[Estimate, ...]
    coefficients: Coefficients
    tau: float
    flying_s: float
    segments: list[tuple[int, int]]
    blocks: int
    dt: float
    residual_rms: tuple[float, float, float]   # rad/s² per equation

    def __getitem__(self, name: str) -> Estimate:
        return next(e for e in self.estimates if e.name == name)


def _profile_tau(data: FlightData, scales: list[float]) -> float:
    """The lag [s] minimising the instruments' criterion sum_i e_i' P_Z e_i / scales_i, on a grid
    and then by golden section."""
    def cost(tau: float) -> float:
        return sum(p / sc for p, sc in zip(iv_fit(data.regression(tau))[2], scales))

    grid = np.linspace(0.0, TAU_MAX, 11)
    costs = [cost(t) for t in grid]
    i = int(np.argmin(costs))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    g = (math.sqrt(5) - 1) / 2
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = cost(x1), cost(x2)
    while hi - lo > 5e-4:
        if f1 < f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = cost(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = cost(x2)
    return float(min((costs[i], grid[i]), (f1, x1), (f2, x2))[1])


def _coefficients(beta: Array) -> tuple[Coefficients, float]:
    values, k = {}, 0
    for names in EQUATIONS:
        for n in names:
            values[n] = float(beta[k])
            k += 1
    return Coefficients(**values), float(beta[k]) if k < len(beta) else 0.0


def _sandwich(reg: Regression, thetas: list[Array], rss: list[float], dX: list[Array]) -> Array:
    """Cluster-robust GMM covariance of [theta_p, theta_e, theta_lam(, tau)] over the blocks.

    Moments Z_i' e_i per equation, weighted by (sigma_i² Z_i' Z_i)^-1 (two-stage least squares);
    G their Jacobian, S the blocks' outer products: (G'WG)^-1 G'W S W G (G'WG)^-1.
    """
    sizes, qs = [len(t) for t in thetas], [Z.shape[1] for Z in reg.Z]
    P = sum(sizes) + 1
    B = int(reg.block.max()) + 1
    Gm = np.zeros((sum(qs), P))
    W = np.zeros((sum(qs), sum(qs)))
    scores = np.zeros((B, sum(qs)))
    at, mq = 0, 0
    for i, (X, Z) in enumerate(zip(reg.X, reg.Z)):
        sl = slice(mq, mq + qs[i])
        Gm[sl, at:at + sizes[i]] = Z.T @ X
        Gm[sl, -1] = Z.T @ dX[i]
        W[sl, sl] = np.linalg.inv(Z.T @ Z) * len(reg.block) / rss[i]
        e = reg.a[i] - X @ thetas[i]
        for j in range(qs[i]):
            scores[:, mq + j] = np.bincount(reg.block, weights=Z[:, j] * e, minlength=B)
        at, mq = at + sizes[i], mq + qs[i]
    # the accelerations are second differences, so a block's moments hold edge terms that its
    # neighbour's cancel: adjacent blocks of a segment enter with their cross products (their
    # filtered noise is correlated over a fraction of a block only)
    S = scores.T @ scores
    same = np.flatnonzero(reg.block_segment[1:] == reg.block_segment[:-1])
    cross = scores[same].T @ scores[same + 1]
    S = B / (B - 1) * (S + CROSS_WEIGHT * (cross + cross.T))
    lam, vec = np.linalg.eigh(S)
    S = (vec * np.maximum(lam, 0.0)) @ vec.T                             # kept positive semidefinite
    bread = np.linalg.inv(Gm.T @ W @ Gm)
    return bread @ (Gm.T @ W @ S @ W @ Gm) @ bread


def identify(flight: Flight, rig: HeliParams, table1: HeliParams | None = None) -> Identification:
    """Fit the model's coefficients and the motor lag to a flight; ``rig`` gives the stops and the
    inertias, and with ``table1`` (default: Table 1) the values the estimates are compared with."""
    table1 = table1 if table1 is not None else HeliParams()
    segs = flying_segments(flight, rig)
    if not segs:
        raise IdentifyError("never flown: in no stretch of the recording is the arm off the table and clear "
                            f"of the stops for {SETTLE_S + MIN_SEGMENT_S:.1f} s")
    data = FlightData(flight, rig, segs, LabFilter(flight.dt))
    flying, blocks = data.seconds, data.blocks
    if blocks < MIN_BLOCKS:
        raise IdentifyError(f"too short: {flying:.1f} s of flight clear of the stops; identification needs "
                            f"at least {MIN_BLOCKS * BLOCK_S:.0f} s")
    # two steps: equations weighted by their accelerations' spread, then by their residuals' there
    tau = _profile_tau(data, [float(np.var(a)) * len(a) for a in data.a])
    tau = _profile_tau(data, iv_fit(data.regression(tau))[1])
    reg = data.regression(tau)
    thetas, rss, _ = iv_fit(reg)
    h = 1e-4                                                            # s, one-sided at the search's edge
    lo, hi = max(tau - h, 0.0), tau + h
    up, dn = data.regression(hi), data.regression(lo)
    dX = [(up.X[i] - dn.X[i]) @ thetas[i] / (hi - lo) for i in range(3)]
    beta = np.concatenate(thetas + [np.array([tau])])
    cov = _sandwich(reg, thetas, rss, dX)
    q = float(student_t.ppf(0.5 + LEVEL / 2, blocks - 1))

    def values(b: Array) -> Array:
        c, lag = _coefficients(b)
        return np.array([p.of(c, lag, rig) for p in PARAMETERS])

    v0 = values(beta)
    steps = 1e-3 * np.sqrt(np.maximum(np.diag(cov), 1e-30))
    grad = np.column_stack([(values(beta + s * e) - values(beta - s * e)) / (2 * s)
                            for s, e in zip(steps, np.eye(len(beta)))])
    se = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", grad, cov, grad), 0.0))
    ests = []
    for p, v, s in zip(PARAMETERS, v0, se):
        ests.append(Estimate(p.name, p.label, p.unit, float(v), float(s), float(v - q * s), float(v + q * s),
                             p.of_rig(rig), p.of_rig(table1)))
    coefs, _ = _coefficients(beta)
    rms = tuple(math.sqrt(r / len(reg.block)) for r in rss)
    return Identification(tuple(ests), coefs, tau, flying, segs, blocks, flight.dt, rms)  # type: ignore[arg-type]
