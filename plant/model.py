"""Equations of motion (8) of the 3-DOF helicopter, their linearisation and the reduced models.

The state ``x = [p, pdot, e, edot, lam, lamdot]`` (shape ``(..., 6)``), the input
``u = [Vf, Vb]`` [V] and the outputs ``y = [p, e, lam]`` are tabled in :mod:`plant.signals`;
every index here is one of its names. The sum and difference ``Vs = Vf + Vb``, ``Vd = Vf - Vb``
(7) are what the linear controllers use; :func:`mix` and :func:`unmix` are the one motor mix
(floats or arrays), :func:`to_motor` and :func:`to_sum_diff` its stacked forms.

Linear models (deviations from the hover equilibrium p = e = lam = 0, Vs = V_s*, Vd = 0) use
``u = [Vs~, Vd~]`` as in the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from plant.params import HeliParams
from plant.signals import E, EDOT, LAM, LAMDOT, OUTPUT, P, PDOT, STATE, VB, VD, VF, VS

STATE_NAMES = STATE.names
OUTPUT_NAMES = OUTPUT.names

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Coefficients:
    """Per-rig coefficients of the accelerations, plus the optional non-ideal terms.

    ``friction`` are viscous coefficients [N m s/rad] on pitch, elevation and travel;
    ``pitch_bias`` is a constant torque on pitch [N m] (a small mass imbalance).
    """

    a_p: float          # L1/J_p
    a_eg: float         # L2/J_e
    a_es: float         # L3/J_e
    a_lam: float        # L4/J_lam
    b_p: float = 0.0    # friction / J_p
    b_e: float = 0.0
    b_lam: float = 0.0
    bias_p: float = 0.0  # pitch_bias / J_p

    @classmethod
    def from_params(cls, prm: HeliParams, friction: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    pitch_bias: float = 0.0) -> "Coefficients":
        return cls(a_p=prm.l1 / prm.j_p, a_eg=prm.l2 / prm.j_e, a_es=prm.l3 / prm.j_e,
                   a_lam=prm.l4 / prm.j_lam, b_p=friction[0] / prm.j_p,
                   b_e=friction[1] / prm.j_e, b_lam=friction[2] / prm.j_lam,
                   bias_p=pitch_bias / prm.j_p)


def accelerations(p, pdot, e, edot, lamdot, vs, vd, c: Coefficients,
                  cos: Callable = math.cos, sin: Callable = math.sin):
    """Angular accelerations of eq. (8) with optional friction and pitch bias.

    Works on Python floats (``cos=math.cos``) or numpy arrays of any broadcastable shape
    (``cos=np.cos``): one source of the equations for the scalar simulator and batched sweeps.

    Returns
    -------
    (pddot, eddot, lamddot) : rad/s^2
    """
    cp = cos(p)
    pddot = c.a_p * vd - c.b_p * pdot + c.bias_p * cp
    eddot = c.a_eg * cos(e) + c.a_es * vs * cp - c.b_e * edot
    lamddot = c.a_lam * vs * cos(e) * sin(p) - c.b_lam * lamdot
    return pddot, eddot, lamddot


def mix(vs, vd):
    """The motor mix, eq. (7) inverted: (Vs, Vd) -> (Vf, Vb) = ((Vs + Vd)/2, (Vs - Vd)/2).

    Takes floats (the loop's tick) or arrays of any shape (batched sweeps) alike.
    """
    return (vs + vd) * 0.5, (vs - vd) * 0.5


def unmix(vf, vb):
    """Eq. (7): (Vf, Vb) -> (Vs, Vd) = (Vf + Vb, Vf - Vb), floats or arrays."""
    return vf + vb, vf - vb


def to_sum_diff(u: Array) -> Array:
    """[Vf, Vb] -> [Vs, Vd] along the last axis."""
    u = np.asarray(u, dtype=float)
    return np.stack(unmix(u[..., VF], u[..., VB]), axis=-1)


def to_motor(w: Array) -> Array:
    """[Vs, Vd] -> [Vf, Vb] along the last axis: Vf = (Vs + Vd)/2, Vb = (Vs - Vd)/2."""
    w = np.asarray(w, dtype=float)
    return np.stack(mix(w[..., VS], w[..., VD]), axis=-1)


def dynamics(x: Array, u: Array, params: HeliParams) -> Array:
    """Time derivative of the state, eq. (8), for ideal motors (no friction, no imbalance).

    Parameters
    ----------
    x : (..., 6) state [p, pdot, e, edot, lam, lamdot]
    u : (..., 2) motor voltages [Vf, Vb] in V
    params : rig parameters

    Returns
    -------
    xdot : (..., 6)
    """
    x = np.asarray(x, dtype=float)
    w = to_sum_diff(u)
    c = Coefficients.from_params(params)
    pdd, edd, ldd = accelerations(x[..., P], x[..., PDOT], x[..., E], x[..., EDOT], x[..., LAMDOT],
                                  w[..., VS], w[..., VD], c, cos=np.cos, sin=np.sin)
    return np.stack([x[..., PDOT], pdd, x[..., EDOT], edd, x[..., LAMDOT], ldd], axis=-1)


def equilibrium(params: HeliParams) -> tuple[Array, Array]:
    """Hover equilibrium: x* = 0 and u* = [V_s*/2, V_s*/2] (V_d* = 0, V_s* = -L2/L3)."""
    vs = -params.l2 / params.l3
    return np.zeros(6), np.array([vs / 2, vs / 2])


def linearise(params: HeliParams) -> tuple[Array, Array]:
    """Analytic Jacobians at hover, eq. (16) in state order [p, pdot, e, edot, lam, lamdot].

    Returns
    -------
    A : (6, 6), B : (6, 2) with input u = [Vs~, Vd~]
    """
    A = np.zeros((6, 6))
    A[P, PDOT] = A[E, EDOT] = A[LAM, LAMDOT] = 1.0
    # d(eddot)/de = -L2 sin(e*)/J_e = 0 at e* = 0; d(lamddot)/dp = L4 V_s* cos e* cos p*/J_lam.
    A[LAMDOT, P] = params.k3
    B = np.zeros((6, 2))
    B[EDOT, VS] = params.k2
    B[PDOT, VD] = params.k1
    return A, B


def numerical_jacobian(params: HeliParams, eps: float = 1e-6) -> tuple[Array, Array]:
    """Central finite-difference Jacobians of :func:`dynamics` at hover, u in [Vs, Vd]."""
    x0, u0 = equilibrium(params)
    w0 = to_sum_diff(u0)

    def f(x: Array, w: Array) -> Array:
        return dynamics(x, to_motor(w), params)

    A = np.column_stack([(f(x0 + eps * d, w0) - f(x0 - eps * d, w0)) / (2 * eps) for d in np.eye(6)])
    B = np.column_stack([(f(x0, w0 + eps * d) - f(x0, w0 - eps * d)) / (2 * eps) for d in np.eye(2)])
    return A, B


# --- reduced models of the lab's parts ------------------------------------------------------
PART3_STATES = (P, PDOT, EDOT)       # x = [p, pdot, edot]
OUTPUT_STATE = {"p": P, "e": E, "lam": LAM}   # measured angle -> its state index
OUTPUT_SETS: dict[str, tuple[str, ...]] = {
    "full": ("p", "e", "lam"),       # y = [p, e, lam], eq. (66)
    "elev_travel": ("e", "lam"),     # y = [e, lam], eq. (77)
    "elev_pitch": ("p", "e"),        # y = [p, e], eq. (79): not observable
}


def part3_model(params: HeliParams) -> tuple[Array, Array, Array]:
    """Part 3 model (38): x = [p, pdot, edot], u = [Vs~, Vd~], tracked output C x = [p, edot].

    Returns
    -------
    A : (3, 3), B : (3, 2), C : (2, 3)
    """
    A6, B6 = linearise(params)
    idx = list(PART3_STATES)
    A, B = A6[np.ix_(idx, idx)], B6[idx, :]
    C = np.zeros((2, 3))
    C[0, PART3_STATES.index(P)] = C[1, PART3_STATES.index(EDOT)] = 1.0   # tracked: p, edot
    return A, B, C


def augmented_model(params: HeliParams) -> tuple[Array, Array, Array]:
    """Part 3 P3 model (55): x = [p, pdot, edot, gamma, zeta], gamma' = p - p_c, zeta' = edot - edot_c.

    Returns
    -------
    Abar : (5, 5), Bbar : (5, 2), C : (2, 3) of the underlying 3-state model
    """
    A, B, C = part3_model(params)
    Abar = np.block([[A, np.zeros((3, 2))], [C, np.zeros((2, 2))]])
    Bbar = np.vstack([B, np.zeros((2, 2))])
    return Abar, Bbar, C


def output_names(outputs: str | tuple[str, ...]) -> tuple[str, ...]:
    """An output set by name (:data:`OUTPUT_SETS`) or as measured-angle names, checked."""
    if isinstance(outputs, str):
        try:
            return OUTPUT_SETS[outputs]
        except KeyError:
            raise ValueError(f"unknown output set {outputs!r}; choose from {sorted(OUTPUT_SETS)}") from None
    names = tuple(outputs)
    bad = [n for n in names if n not in OUTPUT_STATE]
    if bad or not names or len(set(names)) != len(names):
        raise ValueError(f"outputs must be distinct names from {list(OUTPUT_NAMES)}, got {list(names)}")
    return names


def output_matrix(outputs: str | tuple[str, ...]) -> Array:
    """C (k, 6) picking the measured angles of an output set (a name or angle names)."""
    names = output_names(outputs)
    C = np.zeros((len(names), 6))
    for row, n in enumerate(names):
        C[row, OUTPUT_STATE[n]] = 1.0
    return C


def part4_model(params: HeliParams, output_set: str = "full") -> tuple[Array, Array, Array]:
    """Part 4 model (63)-(66): the 6-state linearisation with C for an output set."""
    A, B = linearise(params)
    return A, B, output_matrix(output_set)
