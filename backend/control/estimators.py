"""State estimators: the lab's filtered derivative, Luenberger observers and a Kalman filter.

Each estimator maps the measured outputs ``y = [p, e, lam]`` (3,) [rad] and the previous
tick's input deviation ``w = [Vs~, Vd~]`` (2,) [V] to the state estimate
``xhat = [p, pdot, e, edot, lam, lamdot]`` (6,). All run discretised exactly (zero-order hold)
at the loop period; the observers' ZOH matrices come from :mod:`backend.control.designs`.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.control.designs import DERIVATIVE_CUTOFF, LabDesign, ObserverDesign
from plant.signals import OUTPUT, STATE
from plant.signals import ANGLES as _ANGLES
from plant.signals import RATES as _RATES

Array = NDArray[np.float64]
ANGLES = list(_ANGLES)   # p, e, lam in the state (fancy index)
RATES = list(_RATES)     # pdot, edot, lamdot
NX, NY, NW = len(STATE), len(OUTPUT), 2


class Estimator(Protocol):
    def step(self, y: Array, w: Array) -> Array:
        """State estimate (6,) after measuring ``y`` with ``w`` applied over the last period."""

    def reset(self, xhat: Array) -> None:
        """Start from the estimate ``xhat`` (bumpless switching)."""


class FilteredDerivative:
    """Angles as measured, rates from ``wc s/(s + wc)`` per angle (the lab's 50 s/(s + 50)).

    The filter state ``z`` is a low-passed copy of ``y``; the rate is ``wc (y - z)``, and
    ``z+ = a z + (1 - a) y`` with ``a = exp(-wc dt)`` is its exact ZOH.
    """

    def __init__(self, dt: float, cutoff: float = DERIVATIVE_CUTOFF) -> None:
        self.wc, self.a = cutoff, math.exp(-cutoff * dt)
        self.z: Array | None = None

    def step(self, y: Array, w: Array) -> Array:
        if self.z is None:
            self.z = np.array(y, dtype=float)
        xhat = np.empty(6)
        xhat[ANGLES] = y
        xhat[RATES] = self.wc * (y - self.z)
        self.z = self.a * self.z + (1.0 - self.a) * y
        return xhat

    def reset(self, xhat: Array) -> None:
        self.z = xhat[ANGLES] - xhat[RATES] / self.wc


class LinearObserver:
    """Luenberger or steady-state Kalman observer x+ = Phi x + Gu w + Gy y_sel (current form).

    The estimate returned at tick k has seen y_k: ``xhat_k = Phi xhat_{k-1} + Gu w_{k-1} + Gy y_k``.
    At an equilibrium this is unbiased, and eig(Phi) = exp(eig(A - L C) dt).
    """

    def __init__(self, design: ObserverDesign, x0: Array | None = None) -> None:
        self.d = design
        # One matrix [Phi Gu Gy3] on z = [x; w; y], with Gy3 holding Gy on all three measured
        # angles (zero columns for outputs the set does not use): one matmul per tick.
        self._M = np.zeros((NX, NX + NW + NY))
        self._M[:, :NX], self._M[:, NX:NX + NW] = design.Phi, design.Gu
        for col, name in enumerate(design.outputs):
            self._M[:, NX + NW + OUTPUT.index(name)] = design.Gy[:, col]
        self._z = np.zeros(NX + NW + NY)
        self.x = np.zeros(6) if x0 is None else np.array(x0, dtype=float)
        self._started = x0 is not None

    def step(self, y: Array, w: Array) -> Array:
        if not self._started:
            self.x[ANGLES] = y   # first sample: angles as measured, rates zero
            self._started = True
            return self.x.copy()
        z = self._z
        z[:NX], z[NX:NX + NW], z[NX + NW:] = self.x, w, y
        self.x = self._M @ z
        return self.x

    def reset(self, xhat: Array) -> None:
        self.x = np.array(xhat, dtype=float)
        self._started = True


def build_estimator(name: str, design: LabDesign) -> Estimator:
    """The estimator named in the configuration (see :data:`backend.config.ESTIMATORS`)."""
    if name == "derivative":
        return FilteredDerivative(design.dt)
    return LinearObserver(design.observers[name])
