"""One tick of the lab without clocks or I/O: estimate -> table logic -> control -> safety.

The real-time loop and the headless simulation both run this; the loop adds time, the plant
and the bus around it. Fault bits are tabled in :mod:`backend.control.faults`; latched ones
hold 0 V until an explicit arm. Volts are a tuple of floats ``(Vf, Vb)`` throughout a tick.

The **table logic** (:class:`TableLogic`) shapes the operator's reference before the controller
sees it, from the estimated elevation:

- *on the table* (e within ``TABLE_BAND`` of the table, ``e_min``): the controller's pitch
  authority is 0, so its integrators hold (LQR + I's gamma and zeta, the PD elevation
  integrator), p_c, lamdot_c and vd_ff are 0 and the PD travel loop is off: nothing winds up,
  nothing pitches the head against the table, nothing creeps the travel. A rate mode's "hold"
  (edot_c <= 0) presses down at ``REST_EDOT`` so that the arm waits on the table until the
  operator climbs;
- *take-off*: once e is ``LIFT_BAND`` above the table (hysteresis), the authority ramps from 0
  to 1 over ``TAKEOFF_S``, so a stick held over while on the table becomes a pitch command
  gradually; the integrators resume from the values they held (bumpless);
- *always*: PD's elevation reference moves at most ``EC_RATE`` (a step from the table to hover
  becomes a climb), and the travel-rate governor of :mod:`backend.control.safety` keeps p_c from
  pushing lamdot past the rig's soft limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.control import modes
from backend.control.controllers import Controller, Volts, deviation
from backend.control.designs import LAWS, LabDesign
from backend.control.estimators import Estimator, build_estimator
from backend.control.faults import F_NON_FINITE, F_SATURATED, LATCHING
from backend.control.safety import SoftLimits, govern_travel
from backend.control.signals import R_EC, R_EDOTC, R_LAMDOTC, R_PC, R_VD
from plant.params import HeliParams
from plant.signals import E, LAMDOT, P

Array = NDArray[np.float64]
ZERO: Volts = (0.0, 0.0)
TABLE_BAND = math.radians(2.0)   # rad above e_min: the head rests on the table
LIFT_BAND = math.radians(3.0)    # rad above e_min: the arm has lifted off
TAKEOFF_S = 2.0                  # s: the pitch authority's ramp after lift-off
REST_EDOT = 0.05                 # rad/s: a rate mode's hold on the table presses down this gently
EC_RATE = 0.2                    # rad/s: fastest move of PD's elevation reference


class TableLogic:
    """Whether the head rests on the table, and the reference the controller gets (pure).

    Parameters
    ----------
    params : the rig (its table ``e_min`` [rad] and travel-rate limit)
    dt : the loop period [s]
    """

    def __init__(self, params: HeliParams, dt: float) -> None:
        self.e_table, self.e_lift = params.e_min + TABLE_BAND, params.e_min + LIFT_BAND
        self.dt = dt
        self.limits = SoftLimits.of(params)
        self.on_table: bool | None = None     # None: decided at the next tick
        self.authority = 1.0
        self.e_c: float | None = None         # PD's rate-limited elevation reference [rad]
        self.travel_limited = False           # the governor took some of p_c this tick
        self._r = np.zeros(6)

    def reset(self) -> None:
        """Forget the phase (at arm): the next tick decides it from the elevation."""
        self.on_table, self.e_c = None, None

    def active(self) -> list[str]:
        """What is holding the operator back now: ``"table"`` (on the table, no pitch),
        ``"takeoff"`` (the pitch authority still ramping), ``"travel_rate"`` (the governor)."""
        names = []
        if self.on_table:
            names.append("table")
        elif self.authority < 1.0:
            names.append("takeoff")
        if self.travel_limited:
            names.append("travel_rate")
        return names

    def update(self, e: float) -> float:
        """Advance the phase on the estimated elevation ``e`` [rad]; returns the authority."""
        if self.on_table is None:
            self.on_table = e <= self.e_lift
            self.authority = 0.0 if self.on_table else 1.0
        elif self.on_table and e > self.e_lift:
            self.on_table = False
        elif not self.on_table and e <= self.e_table:
            self.on_table, self.authority = True, 0.0
        if not self.on_table and self.authority < 1.0:
            self.authority = min(1.0, self.authority + self.dt / TAKEOFF_S)
        return self.authority

    def shape(self, mode: str, xhat: Array, r: Array) -> tuple[Array, float]:
        """The reference (6,) the controller gets this tick and its pitch authority in [0, 1].

        The returned array is reused at the next call: copy it to keep it.
        """
        a = self.update(float(xhat[E]))
        out = self._r
        out[:] = r
        asked = a * out[R_PC]
        out[R_PC] = govern_travel(asked, self.limits, float(xhat[LAMDOT]), float(xhat[P]))
        self.travel_limited = out[R_PC] != asked
        out[R_LAMDOTC] *= a
        out[R_VD] *= a
        m = modes.MODE[mode]
        if m.rate and self.on_table and out[R_EDOTC] <= 0.0:
            out[R_EDOTC] = min(out[R_EDOTC], -REST_EDOT)
        elif m.follows_e_c:
            e_c = float(xhat[E]) if self.e_c is None else self.e_c
            step = EC_RATE * self.dt
            self.e_c = out[R_EC] = min(max(out[R_EC], e_c - step), e_c + step)
        return out, a


def build_controller(mode: str, design: LabDesign) -> Controller:
    """The controller of ``mode`` (its law's in :data:`backend.control.designs.LAWS`)."""
    if mode not in LAWS:
        raise ValueError(f"unknown controller mode {mode!r}")
    return LAWS[mode].controller(design)


@dataclass
class TickOut:
    volts: Volts      # (Vf, Vb) written to the plant, clamped
    xhat: Array       # (6,) state estimate
    flags: int        # fault bits of this tick (latched ones included)
    r: Array          # (6,) the reference the controller got, after the table logic (a copy)


class Pipeline:
    """Estimator + controller + clamp, swappable between two ticks.

    ``armed`` False (the start state, and after any latching fault) writes 0 V; the estimator
    keeps running so that arming starts from a good estimate.
    """

    def __init__(self, design: LabDesign) -> None:
        self.design = design
        self.mode, self.estimator_name = design.config.mode, design.config.estimator
        self.estimator: Estimator = build_estimator(self.estimator_name, design)
        self.controller: Controller = build_controller(self.mode, design)
        self.v_max = design.params.v_max
        self.w_prev = np.zeros(2)        # [Vs~, Vd~] applied over the last period
        self.volts: Volts = ZERO
        self.xhat = np.zeros(6)
        self.latched = 0
        self.armed = False
        self.table = TableLogic(design.params, design.dt)

    def arm(self) -> None:
        """Clear latched faults and let the controller drive the motors.

        The controller starts afresh (integrators at zero), as the lab's model does at start.
        """
        self.latched = 0
        self.armed = True
        self.controller = build_controller(self.mode, self.design)
        self.table.reset()

    def disarm(self) -> None:
        """0 V from the next tick on, without a fault (a landing's end); Arm flies again."""
        self.armed = False

    def latch(self, bits: int) -> None:
        """Latch faults (kill, timeouts): 0 V until the next :meth:`arm`."""
        self.latched |= bits & LATCHING
        if self.latched:
            self.armed = False

    def swap(self, design: LabDesign, r: Array) -> None:
        """Install a new design, mode or estimator between two ticks, bumplessly."""
        cfg = design.config
        estimator = build_estimator(cfg.estimator, design)
        estimator.reset(self.xhat)
        controller = build_controller(cfg.mode, design)
        table = self.table
        table.dt, table.limits = design.dt, SoftLimits.of(design.params)
        if modes.MODE[cfg.mode].follows_e_c and (not modes.MODE[self.mode].follows_e_c or table.e_c is None):
            table.e_c = float(self.xhat[E])     # the elevation reference starts where the arm is
            r = np.array(r, dtype=float)
            r[R_EC] = table.e_c
        controller.reset(self.xhat, r, self.volts)
        self.design, self.estimator, self.controller = design, estimator, controller
        self.mode, self.estimator_name = cfg.mode, cfg.estimator
        self.v_max = design.params.v_max

    def tick(self, y: Array, r: Array, extra_flags: int = 0) -> TickOut:
        """Run one period on measurement ``y`` (3,) and reference ``r`` (6,)."""
        flags = extra_flags
        if extra_flags:
            self.latch(extra_flags)
        xhat = self.estimator.step(y, self.w_prev)
        if not (np.isfinite(y).all() and np.isfinite(xhat).all()):
            self.latch(F_NON_FINITE)
            if np.all(np.isfinite(self.xhat)):
                self.estimator.reset(self.xhat)   # do not let the NaN live on in the estimator
            xhat = self.xhat
        else:
            self.xhat = xhat
        r, authority = self.table.shape(self.mode, xhat, r)
        volts = ZERO
        if self.armed:
            vf, vb = self.controller.step(xhat, r, authority)
            if not (math.isfinite(vf) and math.isfinite(vb)):
                self.latch(F_NON_FINITE)
            else:
                lim = self.v_max
                if abs(vf) > lim or abs(vb) > lim:
                    flags |= F_SATURATED
                    vf, vb = min(max(vf, -lim), lim), min(max(vb, -lim), lim)
                volts = (vf, vb)
        if not self.armed:
            volts = ZERO
        self.volts = volts
        self.w_prev[:] = deviation(volts, self.design.params.v_s_star)
        return TickOut(volts, xhat, flags | self.latched, r.copy())
