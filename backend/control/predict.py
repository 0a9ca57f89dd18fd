"""Predicted step responses of the linear closed loops, for the console's tuning panel (pure)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from backend.control.designs import LAWS, LabDesign, TrackingLoop

Array = NDArray[np.float64]


def tracking_loop(d: LabDesign, mode: str) -> TrackingLoop:
    """Linear closed loop (A, B, C) from references to tracked outputs, with their names
    (the mode's law's; empty for a mode without a design)."""
    loop = LAWS[mode].loop
    if loop is None:
        return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), [], []
    return loop(d)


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
