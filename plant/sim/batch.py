"""Many helicopters at once: RK4 on arrays of states, for gain sweeps.

The same equations as :mod:`plant.model` (through :func:`plant.model.accelerations` on numpy
arrays), with friction and the pitch imbalance; motor lag, stops and encoder effects are left
to the scalar :class:`plant.sim.Simulator`. States have shape ``(N, 6)``, volts ``(N, 2)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plant.model import Coefficients, accelerations, unmix
from plant.params import HeliParams
from plant.signals import E, EDOT, LAMDOT, P, PDOT, VB, VF
from plant.sim.simulator import SimConfig

Array = NDArray[np.float64]


class BatchSimulator:
    """RK4 for N rigs of the same parameters with per-rig volts held over ``dt``."""

    def __init__(self, params: HeliParams, dt: float, config: SimConfig = SimConfig.ideal()) -> None:
        self.params, self.dt = params, dt
        self._c = Coefficients.from_params(params, config.friction, -config.pitch_bias)
        self._vsat = (config.v_sat or params.v_max) if config.saturation else np.inf

    def _f(self, X: Array, vs: Array, vd: Array) -> Array:
        pdd, edd, ldd = accelerations(X[:, P], X[:, PDOT], X[:, E], X[:, EDOT], X[:, LAMDOT], vs, vd, self._c,
                                      cos=np.cos, sin=np.sin)
        return np.stack([X[:, PDOT], pdd, X[:, EDOT], edd, X[:, LAMDOT], ldd], axis=1)

    def step(self, X: Array, U: Array) -> Array:
        """States after one ``dt`` with motor volts ``U`` (N, 2) held; returns a new (N, 6)."""
        U = np.clip(U, -self._vsat, self._vsat)
        vs, vd = unmix(U[:, VF], U[:, VB])
        h = self.dt
        k1 = self._f(X, vs, vd)
        k2 = self._f(X + 0.5 * h * k1, vs, vd)
        k3 = self._f(X + 0.5 * h * k2, vs, vd)
        k4 = self._f(X + h * k3, vs, vd)
        return X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
