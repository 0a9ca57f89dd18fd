"""The calibration's measurement: telemetry cut into blocks, a line fitted per block, level blocks averaged.

Telemetry is cut into blocks of :data:`BLOCK_S` seconds; in each block a straight line is
fitted to the measured p and e (its mean and slope: the slope is the block's rate, far less
noisy than a differentiated sample), and the block's mean V_s = V_f + V_b and V_d = V_f - V_b
are kept. A block is *level* when the rig flew armed in feed-forward throughout and

.. math::

    |\\bar e| < 1°,\\quad |\\dot{\\bar e}| < 0.02\\ \\mathrm{rad/s},\\quad |\\bar p| < 2°

(the pitch-trim step also asks :math:`|\\dot{\\bar p}| <` :data:`TRIM_PDOT`). Over level blocks

.. math::

    V_s^* = \\frac{1}{n}\\sum_k \\bar V_{s,k}, \\qquad
    V_{d,\\mathrm{trim}} = \\frac{1}{n}\\sum_k \\bar V_{d,k}

with the spread (standard deviation of the block means) and the standard error beside them:
at hover e is constant, so J_e ë = L2 cos e + L3 V_s cos p = 0 gives V_s* (cos e > 0.9998 for
|e| < 1°), and J_p p̈ = L1 V_d - τ = 0 gives the trim that balances the pitch imbalance τ.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import Any

import numpy as np

from backend.bus.design_wire import matrix_wire
from backend.control.designs import LabDesign

BLOCK_S = 0.5                       # s, one block of the fit
FILL = 0.8                          # a block needs this share of its ticks (telemetry may drop some)
LEVEL_E = math.radians(1.0)         # rad
LEVEL_EDOT = 0.02                   # rad/s
LEVEL_P = math.radians(2.0)         # rad
TRIM_PDOT = 0.05                    # rad/s
COL_T, COL_P, COL_E, COL_LAM, COL_VS, COL_VD, COL_OK = range(7)


def fit_blocks(rows: np.ndarray, block_s: float = BLOCK_S, rate_hz: float = 500.0) -> np.ndarray:
    """Cut telemetry rows into blocks and fit each: one row per complete block.

    Parameters
    ----------
    rows : (n, 7) ``t`` [s], ``p``, ``e``, ``lam`` [rad], ``Vs``, ``Vd`` [V], ``ok`` (1: armed in feed-forward)
    block_s : block length [s]; blocks start at multiples of it in loop time
    rate_hz : the loop rate (a block needs :data:`FILL` of its ticks)

    Returns
    -------
    (m, 8) per block: start [s], mean p, slope of p [rad/s], mean e, slope of e [rad/s], mean Vs,
    mean Vd [V], and 1 where every row was ``ok`` (the last, possibly incomplete block is left out).
    """
    if len(rows) == 0:
        return np.zeros((0, 8))
    idx = np.floor(rows[:, COL_T] / block_s).astype(np.int64)
    out = []
    starts = np.flatnonzero(np.diff(idx, prepend=idx[0] - 1))
    for a, b in zip(starts[:-1], starts[1:]):       # the last block may still be filling
        blk = rows[a:b]
        if len(blk) < FILL * block_s * rate_hz:
            continue
        t = blk[:, COL_T] - blk[:, COL_T].mean()
        tt = float(t @ t)
        slope = (lambda x: float(t @ (x - x.mean())) / tt) if tt > 0 else (lambda x: 0.0)  # noqa: E731
        p, e = blk[:, COL_P], blk[:, COL_E]
        out.append((idx[a] * block_s, p.mean(), slope(p), e.mean(), slope(e), blk[:, COL_VS].mean(),
                    blk[:, COL_VD].mean(), float(blk[:, COL_OK].min())))
    return np.array(out).reshape(-1, 8)


B_T, B_P, B_PDOT, B_E, B_EDOT, B_VS, B_VD, B_OK = range(8)


def level(blocks: np.ndarray, step: str) -> np.ndarray:
    """Which blocks count for ``step`` (``hover`` or ``trim``): boolean mask, shape (m,)."""
    ok = (blocks[:, B_OK] > 0) & (np.abs(blocks[:, B_E]) < LEVEL_E) & (np.abs(blocks[:, B_EDOT]) < LEVEL_EDOT) \
        & (np.abs(blocks[:, B_P]) < LEVEL_P)
    if step == "trim":
        ok &= np.abs(blocks[:, B_PDOT]) < TRIM_PDOT
    return ok


def estimate(blocks: np.ndarray, step: str) -> dict[str, Any]:
    """The step's value over its level blocks: mean, spread (std of block means), standard error."""
    values = blocks[level(blocks, step), B_VS if step == "hover" else B_VD]
    n = len(values)
    out: dict[str, Any] = {"blocks": n, "level_s": n * BLOCK_S, "seen_s": len(blocks) * BLOCK_S}
    if n:
        spread = float(values.std(ddof=1)) if n > 1 else 0.0
        out.update(value=float(values.mean()), spread=spread, sem=spread / math.sqrt(n))
    return out


class Measurement:
    """One step's measurement: blocks fitted as telemetry comes, until ``need_s`` level seconds."""

    def __init__(self, step: str, need_s: float, t0: float) -> None:
        self.step, self.need_s, self.t0 = step, need_s, t0
        self.blocks = np.zeros((0, 8))
        self.done_t = t0                   # loop time up to which rows were fitted
        self.running = True
        self.started = datetime.now(timezone.utc).isoformat(timespec="seconds")

    def feed(self, rows: np.ndarray, rate_hz: float) -> None:
        rows = rows[rows[:, COL_T] >= self.done_t]
        new = fit_blocks(rows, BLOCK_S, rate_hz)
        if len(new):
            self.blocks = np.vstack([self.blocks, new])
            self.done_t = float(new[-1, B_T]) + BLOCK_S
        if self.result()["level_s"] >= self.need_s:
            self.running = False

    def result(self) -> dict[str, Any]:
        return {"step": self.step, "running": self.running, "need_s": self.need_s, "started": self.started,
                **estimate(self.blocks, self.step)}


def review_of(design: LabDesign) -> dict[str, Any]:
    """What a rig's calibration gives: its calibration entries, K_f, K1-K3 and the LQR gains."""
    p = design.params
    return {"v_s_star": p.v_s_star, "v_d_trim": p.v_d_trim, "k_f": p.k_f, "pitch_imbalance": p.pitch_imbalance,
            "K1": p.k1, "K2": p.k2, "K3": p.k3, "lqr_K": matrix_wire(design.lqr.K),
            "lqr_i_K": matrix_wire(design.lqr_i.K)}


