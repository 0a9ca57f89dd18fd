"""Every design of the lab from one rig and one configuration: PD, LQR, LQR + I, observers, Kalman.

:func:`design_lab` is what ``helilab design`` prints and what the backend swaps in on a live
change. It is pure and either returns a complete :class:`LabDesign` or raises
:class:`~backend.control.synthesis.DesignError` naming the configuration entry at fault.

:data:`LAWS` registers each controller mode of :mod:`backend.control.modes` by name: the
controller that flies it, its design's wire entries and its linear tracking loop.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from backend.control.config import LabConfig, complex_poles, load_config
from backend.control.controllers import LQR, LQRI, Controller, Feedforward, PDTravel
from backend.control.synthesis import (DesignError, appendix_c_poles, check_finite, check_observable,
                                        check_stable, lqr, place_observer, reference_gain)
from plant.encoders import resolutions
from plant.model import (OUTPUT_SETS, augmented_model, output_matrix, output_names, part3_model,
                         part4_model)
from plant.params import HeliParams, load_rig
from plant.sim.simulator import SimConfig, Simulator
from plant.signals import EDOT, LAMDOT, PDOT

Array = NDArray[np.float64]
DERIVATIVE_CUTOFF = 50.0   # rad/s, the lab's 50 s/(s + 50)
MIN_MEASUREMENT_STD = 1e-4  # rad, floor of the Kalman filter's measurement noise


@dataclass(frozen=True)
class StateFeedback:
    """u = P r - K x on the Part 3 state (K (2, n), P (2, 2), S the Riccati solution)."""

    K: Array
    P: Array
    S: Array
    poles: Array


@dataclass(frozen=True)
class ObserverDesign:
    """Continuous L and its exact ZOH discretisation x+ = Phi x + Gu u + Gy y."""

    outputs: tuple[str, ...]   # measured angles used, from "p", "e", "lam"
    C: Array
    L: Array
    poles: Array
    Phi: Array
    Gu: Array
    Gy: Array


@dataclass(frozen=True)
class LabDesign:
    """All gains for one rig and configuration at the loop period ``dt``."""

    params: HeliParams
    config: LabConfig
    dt: float
    pd_poles: Array          # pitch PD (2), travel-rate pole (1), elevation PID (3)
    lqr: StateFeedback
    lqr_i: StateFeedback
    observers: dict[str, ObserverDesign]   # "full", "elev_travel", "kalman"

    def closed_loop_poles(self, mode: str) -> Array:
        """Poles of the mode's closed loop (a mode without a design, feed-forward: the open loop's)."""
        gains = LAWS[mode].gains
        if gains is not None:
            return gains(self)["poles"]
        return np.linalg.eigvals(part3_model(self.params)[0])


def discretise_observer(A: Array, B: Array, C: Array, L: Array, dt: float) -> tuple[Array, Array, Array]:
    """Exact zero-order-hold discretisation of the Luenberger observer, eq. (69).

    The observer :math:`\\dot{\\hat x} = (A - L C) \\hat x + B u + L y` with u and y held over
    one period h becomes :math:`\\hat x_{k+1} = \\Phi \\hat x_k + G_u u_k + G_y y_k`, read off one
    matrix exponential:

    .. math::

        \\exp\\left( \\begin{bmatrix} A - L C & B & L \\\\ 0 & 0 & 0 \\end{bmatrix} h \\right)
        = \\begin{bmatrix} \\Phi & G_u & G_y \\\\ 0 & I & 0 \\\\ 0 & 0 & I \\end{bmatrix},
        \\qquad \\mathrm{eig}(\\Phi) = e^{\\mathrm{eig}(A - L C)\\, h}.

    Unlike explicit Euler (stable only for :math:`|1 + \\lambda h| < 1`), it keeps observer poles
    near -95 rad/s exact at 2 ms.

    Parameters
    ----------
    A : (n, n) ndarray
    B : (n, m) ndarray
    C : (k, n) ndarray
    L : (n, k) ndarray
        Observer gain.
    dt : float
        The loop period h [s].

    Returns
    -------
    Phi : (n, n) ndarray
    Gu : (n, m) ndarray
    Gy : (n, k) ndarray

    Examples
    --------
    >>> A = np.array([[0.0, 1.0], [0.0, 0.0]]); B = np.array([[0.0], [1.0]])
    >>> C = np.array([[1.0, 0.0]]); L = np.array([[30.0], [200.0]])
    >>> Phi, Gu, Gy = discretise_observer(A, B, C, L, 0.002)
    >>> bool(np.allclose(np.sort(np.linalg.eigvals(Phi)), np.sort(np.exp(np.linalg.eigvals(A - L @ C) * 0.002))))
    True
    """
    n, m, k = A.shape[0], B.shape[1], C.shape[0]
    M = np.zeros((n + m + k, n + m + k))
    M[:n, :n] = A - L @ C
    M[:n, n:n + m] = B
    M[:n, n + m:] = L
    E = expm(M * dt)
    return E[:n, :n], E[:n, n:n + m], E[:n, n + m:]


def pd_poles(params: HeliParams, cfg: LabConfig) -> Array:
    """Linear closed-loop poles of Part 2: pitch PD (22), travel rate (34), elevation PID."""
    pd = cfg.pd
    k1, k2, k3 = params.k1, params.k2, params.k3
    for name in ("kpp", "kpd", "krp", "kep", "kei", "ked"):
        check_finite(getattr(pd, name), f"pd.{name}")
    pitch = np.roots([1.0, k1 * pd.kpd, k1 * pd.kpp])
    travel = np.array([-k3 * pd.krp]) if pd.travel_loop else np.array([])
    elev = np.roots([1.0, k2 * pd.ked, k2 * pd.kep, k2 * pd.kei]) if pd.elevation == "pid" else np.array([])
    poles = np.concatenate([pitch, travel, elev])
    check_stable(pitch, "pd.kpp", "pitch PD loop")
    if pd.travel_loop:
        check_stable(travel, "pd.krp", "travel-rate loop (needs K3 * krp > 0)")
    if elev.size:
        check_stable(elev, "pd.kep", "elevation PID loop")
    return poles


def design_state_feedback(params: HeliParams, cfg: LabConfig) -> tuple[StateFeedback, StateFeedback]:
    """Part 3 LQR (40)-(43) and LQR with integral action (46)-(61)."""
    A, B, C = part3_model(params)
    K, S, poles = lqr(A, B, cfg.lqr.q, cfg.lqr.r, "lqr")
    P = reference_gain(A, B, K, C, "lqr")
    Abar, Bbar, _ = augmented_model(params)
    Ki, Si, poles_i = lqr(Abar, Bbar, cfg.lqr_i.q, cfg.lqr_i.r, "lqr_i")
    Pi = reference_gain(A, B, Ki[:, :3], C, "lqr_i")
    return StateFeedback(K, P, S, poles), StateFeedback(Ki, Pi, Si, poles_i)


def observer_poles(cfg: LabConfig, ref_poles: Array, output_set: str) -> Array:
    """Poles asked of an observer: given explicitly, or by the Appendix C rule from ``ref_poles``
    (the closed loop of the design ``observer.based_on`` names)."""
    ob = cfg.observer
    given = {"full": ob.poles_full, "elev_travel": ob.poles_elev_travel, "custom": ob.poles_custom}[output_set]
    if given:
        return np.asarray(complex_poles(given), dtype=complex)
    r0 = ref_poles[np.argmax(np.abs(ref_poles))]
    slow = ob.slow_elev_travel if output_set == "elev_travel" else ()
    return appendix_c_poles(r0, 6, ob.scale, ob.spacing, slow, "observer")


def design_kalman(params: HeliParams, cfg: LabConfig, measurement_var: Array) -> tuple[Array, Array]:
    """Steady-state Kalman gain (python-control ``lqe``) for y = [p, e, lam]."""
    A, B, C = part4_model(params, "full")
    qstd = np.asarray(cfg.kalman.process_std, dtype=float)
    check_finite(qstd, "kalman.process_std")
    if qstd.shape != (3,) or np.any(qstd <= 0):
        raise DesignError("shape", "needs 3 positive numbers", "kalman.process_std")
    if cfg.kalman.measurement_std:
        rstd = np.asarray(cfg.kalman.measurement_std, dtype=float)
        check_finite(rstd, "kalman.measurement_std")
        if rstd.shape != (3,) or np.any(rstd <= 0):
            raise DesignError("shape", "needs 3 positive numbers", "kalman.measurement_std")
        rvar = rstd**2
    else:
        # an ideal simulator has no noise at all; a floor keeps the Riccati problem well posed
        rvar = np.maximum(np.asarray(measurement_var, dtype=float), MIN_MEASUREMENT_STD**2)
    G = np.zeros((6, 3))       # process noise enters the accelerations
    G[PDOT, 0] = G[EDOT, 1] = G[LAMDOT, 2] = 1.0
    import control            # here, not at the top: the loop process unpickles designs without it

    try:
        L, _, poles = control.lqe(A, G, C, np.diag(qstd**2), np.diag(rvar))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError("unstable", f"no steady-state Kalman gain: {exc}", "kalman") from None
    return np.asarray(L, dtype=float), np.asarray(poles)


class DesignCache:
    """Observer and Kalman designs remembered by their inputs: live retuning often leaves them unchanged.

    Every design here is deterministic, so a remembered result is what computing would return;
    its arrays are made read-only because designs share them. Owned by whoever designs
    repeatedly (the configuration service); safe to share between threads.
    """

    def __init__(self, size: int = 64) -> None:
        self.size = size
        self._memo: dict[tuple, object] = {}
        self._lock = threading.Lock()

    def get(self, key: tuple, compute):
        """``compute()``, remembered under ``key``."""
        with self._lock:
            hit = self._memo.get(key)
        if hit is not None:
            return hit
        hit = compute()
        for v in vars(hit).values():
            if isinstance(v, np.ndarray):
                v.flags.writeable = False
        with self._lock:
            if len(self._memo) >= self.size:
                self._memo.pop(next(iter(self._memo)))
            self._memo[key] = hit
        return hit


def _uncached(key: tuple, compute):
    return compute()


def _observer(A: Array, B: Array, outputs: tuple[str, ...], poles: Array, dt: float, field: str) -> ObserverDesign:
    C = output_matrix(outputs)
    L = place_observer(A, C, poles, field)
    return ObserverDesign(outputs, C, L, np.asarray(poles, dtype=complex), *discretise_observer(A, B, C, L, dt))


def _kalman(params: HeliParams, cfg: LabConfig, measurement_var: Array, A: Array, B: Array) -> ObserverDesign:
    C = output_matrix("full")
    Lk, kpoles = design_kalman(params, cfg, measurement_var)
    return ObserverDesign(OUTPUT_SETS["full"], C, Lk, kpoles, *discretise_observer(A, B, C, Lk, cfg.dt))


def design_lab(params: HeliParams, cfg: LabConfig, measurement_var: Array | None = None,
               cache: DesignCache | None = None) -> LabDesign:
    """Design everything the configuration asks for at the loop period ``1/cfg.rate_hz``.

    Parameters
    ----------
    params : the rig
    cfg : the lab configuration
    measurement_var : (3,) variance of the measured [p, e, lam] [rad^2] for the Kalman filter;
        default: encoder quantisation only.
    cache : remembers observer and Kalman designs between calls (the service's); none: compute all.

    Returns
    -------
    LabDesign
        Every gain and pole; raises :class:`~backend.control.synthesis.DesignError` naming the
        entry at fault instead.
    """
    remember = cache.get if cache is not None else _uncached
    if measurement_var is None:
        measurement_var = resolutions(params) ** 2 / 12.0
    dt = cfg.dt
    pd = pd_poles(params, cfg)
    fb = design_state_feedback(params, cfg)
    A, B = part4_model(params)[:2]
    observers: dict[str, ObserverDesign] = {}
    design = LabDesign(params, cfg, dt, pd, fb[0], fb[1], observers)
    ref_poles = design.closed_loop_poles(cfg.observer.based_on)
    names = ["full", "elev_travel"] + (["custom"] if cfg.estimator == "custom" else [])
    for name in names:
        try:
            outputs = output_names(cfg.observer.custom_outputs if name == "custom" else name)
        except ValueError as exc:
            raise DesignError("shape", str(exc), "observer.custom_outputs") from None
        where = "observer.custom_outputs" if name == "custom" else f"observer.{name}"
        check_observable(A, output_matrix(outputs), where, "y = (" + ", ".join(outputs) + ")")
        poles = np.asarray(observer_poles(cfg, ref_poles, name), dtype=complex)
        field = f"observer.poles_{name}"
        observers[name] = remember(("observer", A.tobytes(), B.tobytes(), outputs, poles.tobytes(), dt, field),
                                    lambda: _observer(A, B, outputs, poles, dt, field))
    mvar = np.asarray(measurement_var, dtype=float)
    observers["kalman"] = remember(("kalman", A.tobytes(), B.tobytes(), cfg.kalman, mvar.tobytes(), dt),
                                    lambda: _kalman(params, cfg, mvar, A, B))
    return design


def measurement_variance(prm: HeliParams, cfg: LabConfig, sim_config: SimConfig) -> Array:
    """The simulator's measurement noise model [rad^2] on [p, e, lam], for the Kalman filter's R."""
    return Simulator(prm, cfg.dt, sim_config).measurement_variance()


def load_design(rig: str | Path = "default", config: str | Path | None = None,
                patch: dict | None = None, sim_config: SimConfig = SimConfig()) -> LabDesign:
    """Rig file + configuration file (+ patch) -> the full design, Kalman noise from the simulator."""
    prm = load_rig(rig)
    cfg = load_config(config)
    if patch:
        cfg = cfg.updated(patch)
    return design_lab(prm, cfg, measurement_variance(prm, cfg, sim_config))


# --- the modes' laws ------------------------------------------------------------------------
TrackingLoop = tuple[Array, Array, Array, list[str], list[str]]   # A, B, C, reference and output names


@dataclass(frozen=True)
class Law:
    """What is particular to one controller mode: its controller, its design's wire entries (the
    ``gains`` its :class:`~backend.control.modes.Mode` names; none without a design of its own)
    and the linear closed loop from its references to the outputs it tracks."""

    controller: Callable[[LabDesign], Controller]
    gains: Callable[[LabDesign], dict[str, Any]] | None = None
    loop: Callable[[LabDesign], TrackingLoop] | None = None


def _feedback(fb: StateFeedback) -> dict[str, Any]:
    return {"K": fb.K, "P": fb.P, "poles": fb.poles}


def _lqr_loop(d: LabDesign) -> TrackingLoop:
    A, B, C = part3_model(d.params)
    return A - B @ d.lqr.K, B @ d.lqr.P, C, ["p_c", "edot_c"], ["p", "edot"]


def _lqr_i_loop(d: LabDesign) -> TrackingLoop:
    Ab, Bb, C = augmented_model(d.params)
    Acl = Ab - Bb @ d.lqr_i.K
    Bcl = Bb @ d.lqr_i.P - np.vstack([np.zeros((3, 2)), np.eye(2)])
    return Acl, Bcl, np.hstack([C, np.zeros((2, 2))]), ["p_c", "edot_c"], ["p", "edot"]


def _pd_loop(d: LabDesign) -> TrackingLoop:
    pd, k1, k2, k3 = d.config.pd, d.params.k1, d.params.k2, d.params.k3
    # x = [p, pdot, lamdot, e, edot, integral of (e_c - e)], r = [lamdot_c, e_c]
    A = np.zeros((6, 6))
    A[0, 1] = 1.0
    A[1, :3] = [-k1 * pd.kpp, -k1 * pd.kpd, -k1 * pd.kpp * pd.krp]
    A[2, 0] = k3
    A[3, 4] = 1.0
    A[4, 3:] = [-k2 * pd.kep, -k2 * pd.ked, k2 * pd.kei]
    A[5, 3] = -1.0
    B = np.zeros((6, 2))
    B[1, 0] = k1 * pd.kpp * pd.krp
    B[4, 1] = k2 * pd.kep
    B[5, 1] = 1.0
    C = np.zeros((3, 6))
    C[0, 0] = C[1, 2] = C[2, 3] = 1.0
    return A, B, C, ["lamdot_c", "e_c"], ["p", "lamdot", "e"]


# keyed by the names of backend.control.modes.MODES; a test holds it complete
LAWS: dict[str, Law] = {
    "feedforward": Law(lambda d: Feedforward(d.params.v_s_star)),
    "pd": Law(lambda d: PDTravel(d.config.pd, d.params.v_s_star, d.params.v_max, d.dt),
              lambda d: {"kpp": d.config.pd.kpp, "kpd": d.config.pd.kpd, "krp": d.config.pd.krp,
                         "poles": d.pd_poles}, _pd_loop),
    "lqr": Law(lambda d: LQR(d.lqr.K, d.lqr.P, d.params.v_s_star), lambda d: _feedback(d.lqr), _lqr_loop),
    "lqr_i": Law(lambda d: LQRI(d.lqr_i.K, d.lqr_i.P, d.params.v_s_star, d.params.v_max, d.dt),
                 lambda d: _feedback(d.lqr_i), _lqr_i_loop),
}
