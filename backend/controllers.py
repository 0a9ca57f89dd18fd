"""Discrete-time controllers of Parts 1-3 as pure step objects with explicit state.

Each controller maps the state estimate ``xhat`` (6,) and the reference ``r`` (6,) to motor
voltages ``[Vf, Vb]`` [V] (before the safety clamp). Reference vector:

=====  ==========  ======  ====================================================
index  name        unit    used by
=====  ==========  ======  ====================================================
0      p_c         rad     pd (pitch loop, added to the travel loop), lqr, lqr_i
1      edot_c      rad/s   lqr, lqr_i
2      e_c         rad     pd with the elevation PID
3      lamdot_c    rad/s   pd travel loop
4      vs_ff       V       feedforward, pd with joystick elevation: V_s - V_s*
5      vd_ff       V       feedforward: V_d
=====  ==========  ======  ====================================================

``reset(xhat, r, volts)`` initialises the controller's own state so that its next output
equals ``volts``: switching or retuning is bumpless wherever the controller has state to do it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.config import FeedforwardConfig, JoystickConfig, PDConfig
from plant.model import E, EDOT, LAMDOT, P, PDOT

Array = NDArray[np.float64]
R_PC, R_EDOTC, R_EC, R_LAMDOTC, R_VS, R_VD = range(6)   # p_c, edot_c adjacent: sliced together
REFERENCE_NAMES = ("p_c", "edot_c", "e_c", "lamdot_c", "vs_ff", "vd_ff")
PART3 = [P, PDOT, EDOT]


def motor_volts(vs_tilde: float, vd: float, vs_star: float) -> Array:
    """[Vs~, Vd] deviation (floats) -> motor volts [Vf, Vb] around the hover sum ``vs_star``."""
    vs = vs_star + float(vs_tilde)
    vd = float(vd)
    return np.array([(vs + vd) * 0.5, (vs - vd) * 0.5])


def deviation(volts: Array, vs_star: float) -> Array:
    """Motor volts [Vf, Vb] -> [Vs~, Vd] = [Vf + Vb - V_s*, Vf - Vb]."""
    return np.array([volts[0] + volts[1] - vs_star, volts[0] - volts[1]])


class Controller(Protocol):
    def step(self, xhat: Array, r: Array) -> Array:
        """Motor volts [Vf, Vb] for this tick; advances internal state by one dt."""

    def reset(self, xhat: Array, r: Array, volts: Array) -> None:
        """Initialise internal state so that the next output equals ``volts``."""


class Feedforward:
    """Part 1 P3: V_s = V_s* + vs_ff, V_d = vd_ff (joystick gains applied in the mapping)."""

    def __init__(self, vs_star: float) -> None:
        self.vs_star = vs_star

    def step(self, xhat: Array, r: Array) -> Array:
        return motor_volts(r[R_VS], r[R_VD], self.vs_star)

    def reset(self, xhat: Array, r: Array, volts: Array) -> None:
        pass


class PDTravel:
    """Part 2: PD pitch (20) on p_c from a P travel-rate loop (32); elevation PID or joystick.

    Anti-windup: the elevation integrator holds while a motor is beyond ``v_max``.
    """

    def __init__(self, cfg: PDConfig, vs_star: float, v_max: float, dt: float) -> None:
        self.cfg, self.vs_star, self.v_max, self.dt = cfg, vs_star, v_max, dt
        self.integral = 0.0   # rad s of elevation error

    def pitch_reference(self, xhat: Array, r: Array) -> float:
        c = self.cfg
        pc = r[R_PC]
        if c.travel_loop:
            pc += c.krp * (r[R_LAMDOTC] - xhat[LAMDOT])
        return float(np.clip(pc, -c.pitch_ref_limit, c.pitch_ref_limit))

    def _vs(self, xhat: Array, r: Array) -> float:
        c = self.cfg
        if c.elevation == "joystick":
            return float(r[R_VS])
        return c.kep * (r[R_EC] - xhat[E]) + c.kei * self.integral - c.ked * xhat[EDOT]

    def step(self, xhat: Array, r: Array) -> Array:
        c = self.cfg
        vd = c.kpp * (self.pitch_reference(xhat, r) - xhat[P]) - c.kpd * xhat[PDOT]
        volts = motor_volts(self._vs(xhat, r), vd, self.vs_star)
        if c.elevation == "pid" and max(abs(volts[0]), abs(volts[1])) < self.v_max:
            self.integral += self.dt * (r[R_EC] - xhat[E])
        return volts

    def reset(self, xhat: Array, r: Array, volts: Array) -> None:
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

    def step(self, xhat: Array, r: Array) -> Array:
        z = self._z
        z[:6], z[6:] = xhat, r[R_PC:R_EDOTC + 1]
        ws, wd = (self._M @ z).tolist()
        return motor_volts(ws, wd, self.vs_star)

    def reset(self, xhat: Array, r: Array, volts: Array) -> None:
        pass


class LQRI:
    """Part 3 P3: u = Pbar r - Kbar [x; gamma; zeta], gamma' = p - p_c, zeta' = edot - edot_c.

    The integrators advance by forward Euler and hold while a motor is beyond ``v_max``
    (conditional-integration anti-windup).
    """

    def __init__(self, K: Array, P_ref: Array, vs_star: float, v_max: float, dt: float) -> None:
        self.K, self.P, self.vs_star, self.v_max, self.dt = K, P_ref, vs_star, v_max, dt
        # one matmul per tick: w = [-Kx6 | P | -Ka] @ [xhat; p_c; edot_c; gamma; zeta]
        self._M = np.hstack([-on_full_state(K[:, :3]), P_ref, -K[:, 3:]])
        self._z = np.zeros(10)      # z[8:] holds the integrators [gamma rad s, zeta rad]

    @property
    def xa(self) -> Array:
        """Integrator states [gamma, zeta], shape (2,)."""
        return self._z[8:].copy()

    def step(self, xhat: Array, r: Array) -> Array:
        z = self._z
        z[:6], z[6:8] = xhat, r[R_PC:R_EDOTC + 1]
        ws, wd = (self._M @ z).tolist()
        volts = motor_volts(ws, wd, self.vs_star)
        vf, vb = volts.tolist()
        if abs(vf) < self.v_max and abs(vb) < self.v_max:
            z[8] += self.dt * (z[P] - z[6])
            z[9] += self.dt * (z[EDOT] - z[7])
        return volts

    def reset(self, xhat: Array, r: Array, volts: Array) -> None:
        target = deviation(volts, self.vs_star)
        K = self.K
        rhs = self.P @ r[[R_PC, R_EDOTC]] - K[:, :3] @ xhat[PART3] - target
        self._z[8:] = np.linalg.lstsq(K[:, 3:], rhs, rcond=None)[0]


def dead_zone(v: float, width: float) -> float:
    """Remove a dead zone of ``width`` around 0 and rescale so that +/-1 still maps to +/-1."""
    v = min(max(float(v), -1.0), 1.0)
    if abs(v) <= width:
        return 0.0
    return math.copysign((abs(v) - width) / (1.0 - width), v)


def joystick_reference(mode: str, jx: float, jy: float, js: JoystickConfig,
                       ff: FeedforwardConfig) -> Array:
    """Map joystick axes (x right +, y down +, in [-1, 1]) to the reference vector, per mode.

    feedforward: vd_ff = k_x x, vs_ff = k_y y (the lab's gains 1 and -3). pd: lamdot_c from x,
    e_c from -y (vs_ff = k_y y for joystick elevation). lqr, lqr_i: p_c from x, edot_c from -y.
    """
    x, y = dead_zone(jx, js.dead_zone), dead_zone(jy, js.dead_zone)
    r = np.zeros(6)
    if mode == "feedforward":
        r[R_VD], r[R_VS] = ff.k_x * x, ff.k_y * y
    elif mode == "pd":
        r[R_LAMDOTC], r[R_EC], r[R_VS] = js.travel_rate_max * x, -js.elevation_max * y, ff.k_y * y
    else:
        r[R_PC], r[R_EDOTC] = js.pitch_max * x, -js.edot_max * y
    return r
