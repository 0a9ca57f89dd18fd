"""Discrete-time controllers of Parts 1-3 as pure step objects with explicit state.

Each controller maps the state estimate ``xhat`` (6,) and the reference ``r`` (6,) to motor
voltages ``(Vf, Vb)`` [V] as a tuple of floats (before the safety clamp). The reference vector
is tabled in :mod:`backend.control.signals`.

``authority`` (in [0, 1], given each tick by the pipeline's table logic) says how much of a
pitch command the controller may give: 0 while the head rests on the table (integrators hold,
the PD travel loop is off), rising to 1 over the take-off (the pipeline scales the reference's
pitch entries by it too).

``reset(xhat, r, volts)`` initialises the controller's own state so that its next output
equals ``volts``: switching or retuning is bumpless wherever the controller has state to do it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.control.config import FeedforwardConfig, JoystickConfig, PDConfig
from backend.control import modes
from backend.control.signals import R_EC, R_EDOTC, R_LAMDOTC, R_PC, R_VD, R_VS, REFERENCE
from plant.model import PART3_STATES, mix, unmix
from plant.signals import E, EDOT, LAMDOT, P, PDOT

Array = NDArray[np.float64]
Volts = tuple[float, float]
PART3 = list(PART3_STATES)
PC_EDOTC = [R_PC, R_EDOTC]          # the references LQR tracks, r = [p_c, edot_c]


def motor_volts(vs_tilde: float, vd: float, vs_star: float) -> Volts:
    """[Vs~, Vd] deviation (floats) -> motor volts (Vf, Vb) around the hover sum ``vs_star``."""
    return mix(vs_star + float(vs_tilde), float(vd))


def deviation(volts: Volts, vs_star: float) -> Volts:
    """Motor volts (Vf, Vb) -> (Vs~, Vd) = (Vf + Vb - V_s*, Vf - Vb)."""
    vs, vd = unmix(float(volts[0]), float(volts[1]))
    return vs - vs_star, vd


class Controller(Protocol):
    def step(self, xhat: Array, r: Array, authority: float = 1.0) -> Volts:
        """Motor volts (Vf, Vb) for this tick; advances internal state by one dt."""

    def reset(self, xhat: Array, r: Array, volts: Volts) -> None:
        """Initialise internal state so that the next output equals ``volts``."""


class Feedforward:
    """Part 1 P3: V_s = V_s* + vs_ff, V_d = vd_ff (joystick gains applied in the mapping)."""

    def __init__(self, vs_star: float) -> None:
        self.vs_star = vs_star

    def step(self, xhat: Array, r: Array, authority: float = 1.0) -> Volts:
        return motor_volts(r[R_VS], r[R_VD], self.vs_star)

    def reset(self, xhat: Array, r: Array, volts: Volts) -> None:
        pass


class PDTravel:
    """Part 2: PD pitch (20) on p_c from a P travel-rate loop (32); elevation PID or joystick.

    Anti-windup: the elevation integrator holds while a motor is beyond ``v_max`` and while the
    head rests on the table (``authority`` 0), where the travel loop is off too.
    """

    def __init__(self, cfg: PDConfig, vs_star: float, v_max: float, dt: float) -> None:
        self.cfg, self.vs_star, self.v_max, self.dt = cfg, vs_star, v_max, dt
        self.integral = 0.0   # rad s of elevation error

    def pitch_reference(self, xhat: Array, r: Array, authority: float = 1.0) -> float:
        """p_c [rad]: the reference's p_c plus the travel loop's (32), scaled by ``authority``."""
        c = self.cfg
        pc = r[R_PC]
        if c.travel_loop:
            pc += authority * c.krp * (r[R_LAMDOTC] - xhat[LAMDOT])
        return float(np.clip(pc, -c.pitch_ref_limit, c.pitch_ref_limit))

    def _vs(self, xhat: Array, r: Array) -> float:
        c = self.cfg
        if c.elevation == "joystick":
            return float(r[R_VS])
        return c.kep * (r[R_EC] - xhat[E]) + c.kei * self.integral - c.ked * xhat[EDOT]

    def step(self, xhat: Array, r: Array, authority: float = 1.0) -> Volts:
        c = self.cfg
        vd = c.kpp * (self.pitch_reference(xhat, r, authority) - xhat[P]) - c.kpd * xhat[PDOT]
        volts = motor_volts(self._vs(xhat, r), vd, self.vs_star)
        if (c.elevation == "pid" and authority > 0.0
                and max(abs(volts[0]), abs(volts[1])) < self.v_max):
            self.integral += self.dt * (r[R_EC] - xhat[E])
        return volts

    def reset(self, xhat: Array, r: Array, volts: Volts) -> None:
        c = self.cfg
        self.integral = 0.0
        if c.elevation == "pid" and c.kei != 0:
            vs_t = deviation(volts, self.vs_star)[0]
            self.integral = (vs_t - c.kep * (r[R_EC] - xhat[E]) + c.ked * xhat[EDOT]) / c.kei


def on_full_state(K: Array) -> Array:
    """A gain on the Part 3 state [p, pdot, edot] as the same gain on the 6-state (zeros elsewhere)."""
    K6 = np.zeros((K.shape[0], 6))
    K6[:, PART3] = K
    return K6


class LQR:
    """Part 3 P2: u = P r - K x on x = [p, pdot, edot], r = [p_c, edot_c], eq. (40)."""

    def __init__(self, K: Array, P_ref: Array, vs_star: float) -> None:
        self.K, self.P, self.vs_star = K, P_ref, vs_star
        # one matmul per tick: w = [-K6 | P] @ [xhat; p_c; edot_c]
        self._M = np.hstack([-on_full_state(K), P_ref])
        self._z = np.zeros(8)

    def step(self, xhat: Array, r: Array, authority: float = 1.0) -> Volts:
        z = self._z
        z[:6], z[6:] = xhat, r[PC_EDOTC]
        ws, wd = (self._M @ z).tolist()
        return motor_volts(ws, wd, self.vs_star)

    def reset(self, xhat: Array, r: Array, volts: Volts) -> None:
        pass


# LQR + I's working vector z = [xhat (6); p_c; edot_c; gamma; zeta]
Z_PC, Z_EDOTC, Z_GAMMA, Z_ZETA, Z_SIZE = 6, 7, 8, 9, 10


class LQRI:
    """LQR with integral action, Part 3 P3, eqs. (46)-(61), as a discrete step object.

    On the Part 3 state :math:`x = [p, \\dot p, \\dot e]` augmented with the integrated
    tracking errors

    .. math:: \\dot\\gamma = p - p_c, \\qquad \\dot\\zeta = \\dot e - \\dot e_c,

    the law is :math:`u = \\bar P r - \\bar K [x; \\gamma; \\zeta]` with
    :math:`u = [\\tilde V_s, \\tilde V_d]`, :math:`r = [p_c, \\dot e_c]`, :math:`\\bar K` from
    :func:`backend.control.synthesis.lqr` on the augmented model and :math:`\\bar P` from
    :func:`backend.control.synthesis.reference_gain` on its plant columns; motor volts are
    then :math:`V_f = (V_s^* + \\tilde V_s + \\tilde V_d)/2`, :math:`V_b = (V_s^* + \\tilde V_s - \\tilde V_d)/2`.
    The integrators advance by forward Euler at the loop period and hold while a motor is beyond
    ``v_max`` (conditional-integration anti-windup) and while the head rests on the table
    (``authority`` 0). :meth:`reset` sets them so that the next output equals given volts
    (bumpless switching).

    Parameters
    ----------
    K : (2, 5) ndarray
        :math:`\\bar K`, columns p, pdot, edot, gamma, zeta.
    P_ref : (2, 2) ndarray
        :math:`\\bar P`.
    vs_star : float
        Hover voltage sum V_s* [V].
    v_max : float
        Per-motor limit [V].
    dt : float
        Loop period [s].

    Examples
    --------
    >>> import numpy as np
    >>> from plant.params import HeliParams
    >>> from backend.control.config import LabConfig
    >>> from backend.control.designs import design_lab
    >>> d = design_lab(HeliParams(), LabConfig())
    >>> c = LQRI(d.lqr_i.K, d.lqr_i.P, 6.88, 5.0, 0.002)
    >>> c.step(np.zeros(6), np.zeros(6))          # at hover with no error: V_s*/2 each
    (3.44, 3.44)
    """

    def __init__(self, K: Array, P_ref: Array, vs_star: float, v_max: float, dt: float) -> None:
        self.K, self.P, self.vs_star, self.v_max, self.dt = K, P_ref, vs_star, v_max, dt
        # one matmul per tick: w = [-Kx6 | P | -Ka] @ z, z = [xhat; p_c; edot_c; gamma; zeta]
        self._M = np.hstack([-on_full_state(K[:, :3]), P_ref, -K[:, 3:]])
        self._z = np.zeros(Z_SIZE)

    @property
    def xa(self) -> Array:
        """Integrator states [gamma, zeta], shape (2,)."""
        return self._z[Z_GAMMA:].copy()

    def step(self, xhat: Array, r: Array, authority: float = 1.0) -> Volts:
        z = self._z
        z[:Z_PC], z[Z_PC:Z_GAMMA] = xhat, r[PC_EDOTC]
        ws, wd = (self._M @ z).tolist()
        vf, vb = volts = motor_volts(ws, wd, self.vs_star)
        if authority > 0.0 and abs(vf) < self.v_max and abs(vb) < self.v_max:
            z[Z_GAMMA] += self.dt * (z[P] - z[Z_PC])          # gamma' = p - p_c
            z[Z_ZETA] += self.dt * (z[EDOT] - z[Z_EDOTC])     # zeta' = edot - edot_c
        return volts

    def reset(self, xhat: Array, r: Array, volts: Volts) -> None:
        target = np.asarray(deviation(volts, self.vs_star))
        K = self.K
        rhs = self.P @ r[PC_EDOTC] - K[:, :3] @ xhat[PART3] - target
        self._z[Z_GAMMA:] = np.linalg.lstsq(K[:, 3:], rhs, rcond=None)[0]


def dead_zone(v: float, width: float) -> float:
    """Remove a dead zone of ``width`` around 0 and rescale so that +/-1 still maps to +/-1."""
    v = min(max(float(v), -1.0), 1.0)
    if abs(v) <= width:
        return 0.0
    return math.copysign((abs(v) - width) / (1.0 - width), v)


def joystick_reference(mode: str, jx: float, jy: float, js: JoystickConfig,
                       ff: FeedforwardConfig) -> Array:
    """Map joystick axes (x right +, y down +, in [-1, 1]) to the reference vector, per mode.

    Each mode's mapping is its ``joystick`` entry in :mod:`backend.control.modes`, e.g.
    feedforward: vd_ff = k_x x, vs_ff = k_y y (the lab's gains 1 and -3). pd: lamdot_c from x,
    e_c from -y (vs_ff = k_y y for joystick elevation). lqr, lqr_i: p_c from x, edot_c from -y.
    """
    axes = {"x": dead_zone(jx, js.dead_zone), "y": dead_zone(jy, js.dead_zone)}
    sections = {"joystick": js, "feedforward": ff}
    r = np.zeros(6)
    for s in modes.MODE[mode].joystick:
        section, _, entry = s.gain.partition(".")
        r[REFERENCE.index(s.reference)] = s.sign * getattr(sections[section], entry) * axes[s.axis]
    return r
