"""Fixed-step simulator of the helicopter with the effects a real rig shows.

The simulator advances in lockstep with the controller: :meth:`Simulator.step` holds the
commanded volts for one step ``dt`` (zero-order hold) and integrates with RK4 (default) or the
lab's explicit Euler. It is deterministic for a given seed.

Effects, each switchable in :class:`SimConfig` (defaults in brackets):

=================  ==========================================================  ===============
effect             model                                                       default
=================  ==========================================================  ===============
saturation         each motor's command clipped to +/- ``v_sat``                on, rig v_max
quantisation       angles read through the encoders (4096/4096/8192 per rev)   on
noise              Gaussian noise on the angles before quantisation            off (0 rad)
stops              table at e = -e_off (holding pitch and travel while the     on
                   head rests on it), top at -e_off + span, pitch +/- limit
imbalance          constant pitch torque, front heavier                        1.5e-3 N m
motor lag          first-order lag of each motor's effective voltage           tau 0.03 s
friction           viscous on pitch, elevation, travel                         (2e-3, 1e-2, 2e-2) N m s
cubic thrust       F = K_f ((1-c) V + c V^3/V0^2), V0 = V_s*/2 (same hover)     off (c = 0)
=================  ==========================================================  ===============

Internal state: the 6 states of :mod:`plant.signals` (same indices) followed by the two motors'
effective voltages ``mf, mb`` [V] (equal to the commands when the lag is off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from plant.encoders import resolutions
from plant.model import Coefficients, accelerations
from plant.params import HeliParams
from plant.signals import E, EDOT, LAM, LAMDOT, P, PDOT

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SimConfig:
    """Simulator options; see the module table for what each effect does."""

    integrator: str = "rk4"                  # "rk4" or "euler" (the lab's 500 Hz Euler)
    saturation: bool = True
    v_sat: float | None = None               # V per motor; None: the rig's v_max
    quantisation: bool = True
    noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)   # rad on [p, e, lam]
    stops: bool = True
    pitch_bias: float = 1.5e-3               # N m
    motor_tau: float = 0.03                  # s; 0 switches the lag off
    friction: tuple[float, float, float] = (2e-3, 1e-2, 2e-2)  # N m s/rad
    cubic_thrust: float = 0.0                # c in [0, 1)
    seed: int = 0
    truth: HeliParams | None = None          # the rig simulated, when it differs from the file the backend reads

    def __post_init__(self) -> None:
        if self.integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator must be 'rk4' or 'euler', got {self.integrator!r}")
        if not 0.0 <= self.cubic_thrust < 1.0:
            raise ValueError("cubic_thrust must be in [0, 1)")
        if self.motor_tau < 0 or any(s < 0 for s in self.noise_std):
            raise ValueError("motor_tau and noise_std must be non-negative")

    @classmethod
    def ideal(cls, **overrides: object) -> "SimConfig":
        """Every effect off: the plant is exactly eq. (8)."""
        base = cls(saturation=False, quantisation=False, stops=False, pitch_bias=0.0,
                   motor_tau=0.0, friction=(0.0, 0.0, 0.0), cubic_thrust=0.0)
        return replace(base, **overrides)  # type: ignore[arg-type]


def rest_state(params: HeliParams) -> Array:
    """The arm resting on the table, level pitch, at rest: shape (6,)."""
    x = np.zeros(6)
    x[E] = params.e_min
    return x


class Simulator:
    """Nonlinear helicopter simulator, stepped with a fixed ``dt`` [s].

    Parameters
    ----------
    params : the rig simulated (``config.truth`` instead, when given: a rig whose file is off)
    dt : step [s], the loop period
    config : effects and integrator
    x0 : (6,) initial state; default the arm resting on the table
    """

    def __init__(self, params: HeliParams, dt: float, config: SimConfig = SimConfig(),
                 x0: Array | None = None) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive, got {dt}")
        params = config.truth if config.truth is not None else params
        self.params, self.dt, self.config = params, dt, config
        self._c = Coefficients.from_params(params, config.friction, -config.pitch_bias)
        self._vsat = (config.v_sat if config.v_sat is not None else params.v_max) if config.saturation else math.inf
        self._res = resolutions(params).tolist()
        tau = config.motor_tau
        self._lag_half = math.exp(-dt / (2 * tau)) if tau > 0 else 0.0
        self._lag_full = self._lag_half**2
        self._rng = np.random.default_rng(config.seed)
        self._noise = np.zeros((0, 3))
        self._noise_i = 0
        self.t = 0.0
        self.reset(rest_state(params) if x0 is None else x0)

    def reset(self, x0: Array, motors: Array = (0.0, 0.0)) -> None:
        """Set the 6-state and the motors' effective voltages [mf, mb] [V]."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (6,):
            raise ValueError(f"x0 must have shape (6,), got {x0.shape}")
        self._s = [*x0.tolist(), float(motors[0]), float(motors[1])]

    @property
    def state(self) -> Array:
        """True state [p, pdot, e, edot, lam, lamdot], shape (6,)."""
        return np.array(self._s[:6])

    def state_list(self) -> list[float]:
        """True state as a list of floats (cheaper than :attr:`state` in hot loops)."""
        return self._s[:6]

    @property
    def motor_volts(self) -> Array:
        """Effective motor voltages [mf, mb] after saturation and lag, shape (2,)."""
        return np.array(self._s[6:])

    def _thrust_volts(self, v: float) -> float:
        c = self.config.cubic_thrust
        if c == 0.0:
            return v
        v0 = self.params.v_s_star / 2
        return (1 - c) * v + c * v * v * v / (v0 * v0)

    def _inputs(self, mf: float, mb: float) -> tuple[float, float]:
        """Effective motor voltages -> (Vs, Vd) of thrust, through the thrust curve."""
        if self.config.cubic_thrust:
            mf, mb = self._thrust_volts(mf), self._thrust_volts(mb)
        return mf + mb, mf - mb

    def step(self, u: Array) -> None:
        """Hold motor voltages ``u = [Vf, Vb]`` [V] for one ``dt`` and integrate.

        The motor lag is linear with a held input, so it is integrated exactly; RK4 (or Euler)
        integrates the mechanics with the motors' voltages at the stage times.
        """
        lim = self._vsat
        vf = min(max(float(u[0]), -lim), lim)
        vb = min(max(float(u[1]), -lim), lim)
        p, pd, e, ed, lam, ld, mf, mb = self._s
        h, c = self.dt, self._c
        if self.config.motor_tau > 0:
            ah, a1 = self._lag_half, self._lag_full
            mfh, mbh = vf + (mf - vf) * ah, vb + (mb - vb) * ah
            mf1, mb1 = vf + (mf - vf) * a1, vb + (mb - vb) * a1
        else:
            mf = mfh = mf1 = vf
            mb = mbh = mb1 = vb
        vs0, vd0 = self._inputs(mf, mb)
        q1, r1, t1 = accelerations(p, pd, e, ed, ld, vs0, vd0, c)
        if self.config.integrator == "euler":
            s = [p + h * pd, pd + h * q1, e + h * ed, ed + h * r1, lam + h * ld, ld + h * t1, mf1, mb1]
        else:
            hh = 0.5 * h
            vsh, vdh = self._inputs(mfh, mbh)
            vs1, vd1 = self._inputs(mf1, mb1)
            pd2, ed2, ld2 = pd + hh * q1, ed + hh * r1, ld + hh * t1
            q2, r2, t2 = accelerations(p + hh * pd, pd2, e + hh * ed, ed2, ld2, vsh, vdh, c)
            pd3, ed3, ld3 = pd + hh * q2, ed + hh * r2, ld + hh * t2
            q3, r3, t3 = accelerations(p + hh * pd2, pd3, e + hh * ed2, ed3, ld3, vsh, vdh, c)
            pd4, ed4, ld4 = pd + h * q3, ed + h * r3, ld + h * t3
            q4, r4, t4 = accelerations(p + h * pd3, pd4, e + h * ed3, ed4, ld4, vs1, vd1, c)
            h6 = h / 6.0
            s = [p + h6 * (pd + 2.0 * pd2 + 2.0 * pd3 + pd4), pd + h6 * (q1 + 2.0 * q2 + 2.0 * q3 + q4),
                 e + h6 * (ed + 2.0 * ed2 + 2.0 * ed3 + ed4), ed + h6 * (r1 + 2.0 * r2 + 2.0 * r3 + r4),
                 lam + h6 * (ld + 2.0 * ld2 + 2.0 * ld3 + ld4), ld + h6 * (t1 + 2.0 * t2 + 2.0 * t3 + t4),
                 mf1, mb1]
        if self.config.stops:
            self._apply_stops(s)
        self._s = s
        self.t += h

    def _apply_stops(self, s: list[float]) -> None:
        prm = self.params
        lim = prm.pitch_limit
        if s[P] > lim:
            s[P], s[PDOT] = lim, min(s[PDOT], 0.0)
        elif s[P] < -lim:
            s[P], s[PDOT] = -lim, max(s[PDOT], 0.0)
        if s[E] <= prm.e_min and s[EDOT] <= 0.0:
            # resting on the table: the head sits on it, so pitch and travel are held too
            s[E], s[EDOT] = prm.e_min, 0.0
            s[PDOT] = s[LAMDOT] = 0.0
        elif s[E] > prm.e_max:
            s[E], s[EDOT] = prm.e_max, min(s[EDOT], 0.0)

    def _next_noise(self) -> list[float]:
        if self._noise_i >= len(self._noise):
            self._noise = self._rng.standard_normal((4096, 3)) * np.asarray(self.config.noise_std)
            self._noise_i = 0
        row = self._noise[self._noise_i]
        self._noise_i += 1
        return row.tolist()

    def measure(self) -> Array:
        """Measured outputs y = [p, e, lam] [rad], with noise and encoder quantisation, shape (3,)."""
        s, prm, cfg = self._s, self.params, self.config
        p, e, lam = s[P], s[E], s[LAM]
        if any(cfg.noise_std):
            n = self._next_noise()
            p, e, lam = p + n[0], e + n[1], lam + n[2]
        if cfg.quantisation:
            rp, re, rl = self._res
            p = round((p - prm.p_off) / rp) * rp + prm.p_off
            e = round((e + prm.e_off) / re) * re - prm.e_off
            lam = round(lam / rl) * rl
        return np.array([p, e, lam])

    def measurement_variance(self) -> Array:
        """Variance of the measurement error per output [rad^2]: noise plus q^2/12 quantisation."""
        var = np.asarray(self.config.noise_std, dtype=float) ** 2
        if self.config.quantisation:
            var = var + np.asarray(self._res) ** 2 / 12.0
        return var
