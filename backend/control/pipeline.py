"""One tick of the lab without clocks or I/O: estimate -> control -> safety.

The real-time loop and the headless simulation both run this; the loop adds time, the plant
and the bus around it. Fault bits are tabled in :mod:`backend.control.faults`; latched ones
hold 0 V until an explicit arm. Volts are a tuple of floats ``(Vf, Vb)`` throughout a tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.control.controllers import LQR, LQRI, Controller, Feedforward, PDTravel, Volts, deviation
from backend.control.designs import LabDesign
from backend.control.estimators import Estimator, build_estimator
from backend.control.faults import F_NON_FINITE, F_SATURATED, LATCHING

Array = NDArray[np.float64]
ZERO: Volts = (0.0, 0.0)


def build_controller(mode: str, design: LabDesign) -> Controller:
    prm, cfg = design.params, design.config
    if mode == "feedforward":
        return Feedforward(prm.v_s_star)
    if mode == "pd":
        return PDTravel(cfg.pd, prm.v_s_star, prm.v_max, design.dt)
    if mode == "lqr":
        return LQR(design.lqr.K, design.lqr.P, prm.v_s_star)
    if mode == "lqr_i":
        return LQRI(design.lqr_i.K, design.lqr_i.P, prm.v_s_star, prm.v_max, design.dt)
    raise ValueError(f"unknown controller mode {mode!r}")


@dataclass
class TickOut:
    volts: Volts      # (Vf, Vb) written to the plant, clamped
    xhat: Array       # (6,) state estimate
    flags: int        # fault bits of this tick (latched ones included)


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

    def arm(self) -> None:
        """Clear latched faults and let the controller drive the motors.

        The controller starts afresh (integrators at zero), as the lab's model does at start.
        """
        self.latched = 0
        self.armed = True
        self.controller = build_controller(self.mode, self.design)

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
        volts = ZERO
        if self.armed:
            vf, vb = self.controller.step(xhat, r)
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
        return TickOut(volts, xhat, flags | self.latched)
