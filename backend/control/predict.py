"""Predicted step responses of the linear closed loops, for the console's tuning panel (pure)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from backend.control.designs import LabDesign
from plant.model import augmented_model, part3_model

Array = NDArray[np.float64]


def tracking_loop(d: LabDesign, mode: str) -> tuple[Array, Array, Array, list[str], list[str]]:
    """Linear closed loop (A, B, C) from references to tracked outputs, with their names."""
    prm = d.params
    if mode == "lqr":
        A, B, C = part3_model(prm)
        return A - B @ d.lqr.K, B @ d.lqr.P, C, ["p_c", "edot_c"], ["p", "edot"]
    if mode == "lqr_i":
        Ab, Bb, C = augmented_model(prm)
        Acl = Ab - Bb @ d.lqr_i.K
        Bcl = Bb @ d.lqr_i.P - np.vstack([np.zeros((3, 2)), np.eye(2)])
        return Acl, Bcl, np.hstack([C, np.zeros((2, 2))]), ["p_c", "edot_c"], ["p", "edot"]
    if mode == "pd":
        pd, k1, k2, k3 = d.config.pd, prm.k1, prm.k2, prm.k3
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
    return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), [], []


def step_responses(d: LabDesign, mode: str, horizon: float = 8.0, n: int = 201) -> dict[str, Any]:
    """Unit-step responses of each tracked output to each reference of ``mode``'s linear loop.

    Returns ``{"t": [...], "inputs": [...], "outputs": [...], "y": y[input][output][k]}``.
    """
    A, B, C, ins, outs = tracking_loop(d, mode)
    t = np.linspace(0.0, horizon, n)
    if not ins:
        return {"t": t.tolist(), "inputs": [], "outputs": [], "y": []}
    h = t[1] - t[0]
    nx, nu = B.shape
    M = expm(np.block([[A, B], [np.zeros((nu, nx + nu))]]) * h)
    Ad, Bd = M[:nx, :nx], M[:nx, nx:]
    y = np.zeros((nu, C.shape[0], n))
    for j in range(nu):
        x = np.zeros(nx)
        for k in range(n):
            y[j, :, k] = C @ x
            x = Ad @ x + Bd[:, j]
    return {"t": t.tolist(), "inputs": ins, "outputs": outs, "y": y.tolist()}
