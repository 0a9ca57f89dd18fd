"""Gain sweeps: fly one reference with many LQR designs at once (for tuning studies)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from backend.control.controllers import PART3
from plant.model import mix
from plant.signals import VD, VS
from plant.sim.batch import BatchSimulator
from plant.params import HeliParams

Array = NDArray[np.float64]


def sweep_lqr(params: HeliParams, K: Array, P: Array, r: Array, duration: float, dt: float,
              x0: Array | None = None) -> Array:
    """Fly N LQR gain sets (K (N, 2, 3), P (N, 2, 2)) on reference r = [p_c, edot_c] from hover.

    Returns
    -------
    X : (n_steps + 1, N, 6) true states at the loop rate
    """
    n_sets = K.shape[0]
    sim = BatchSimulator(params, dt)
    X = np.zeros((n_sets, 6)) if x0 is None else np.broadcast_to(x0, (n_sets, 6)).copy()
    Pr = np.einsum("nij,j->ni", P, np.asarray(r, dtype=float))
    vs_star = params.v_s_star
    n = int(round(duration / dt))
    out = np.empty((n + 1, n_sets, 6))
    out[0] = X
    for k in range(n):
        w = Pr - np.einsum("nij,nj->ni", K, X[:, PART3])
        U = np.stack(mix(vs_star + w[:, VS], w[:, VD]), axis=1)
        X = sim.step(X, U)
        out[k + 1] = X
    return out
